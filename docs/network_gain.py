"""How strongly a trained network answers its inputs along the expert's own run
(docs/results.md, "The hybrid taught by the interaction-aware expert").

Runs the config's expert (``dataset.expert``) on one squat, rebuilds the observations it saw,
and prints for each model the median over the squat (every 50th step) of |∂T_R/∂input| per
joint for the measured T_int, the velocity and the target T_intd, by central differences
(step 1e-3 in the input's units).  A gain on the measured T_int near or above one closes a
force loop through the straps that the loop's delay can make ring.

    .venv/bin/python docs/network_gain.py MODEL [MODEL ...] [--config configs/realistic.yaml]
        [--mass 37.8] [--height 1.45] [--cycle-time 6.0]
"""

from __future__ import annotations

import argparse

import numpy as np

from exo.config.registry import make_controller
from exo.net.policy import load_policy
from exo.pipeline.load import load_config
from exo.sim.case import make_case
from exo.sim.simulator import observations, simulate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="+")
    ap.add_argument("--config", default="configs/realistic.yaml")
    ap.add_argument("--mass", type=float, default=37.8)
    ap.add_argument("--height", type=float, default=1.45)
    ap.add_argument("--cycle-time", type=float, default=6.0)
    args = ap.parse_args()
    cfg = load_config(args.config)
    case = make_case(cfg, mass=args.mass, height=args.height, cycle_time=args.cycle_time,
                     trajectory=cfg.trajectories.n_train, control_step=0.002, disturbance=True)
    run = simulate(case, make_controller(cfg.dataset.expert, cfg, None))
    obs = observations(run.series, np.array([args.mass, args.height, case.control_step]))
    print(f"{cfg.dataset.expert} on {args.mass:g} kg / {args.height:g} m, "
          f"{args.cycle_time:g} s squat; median |dT_R/d input| per joint (ankle / knee / hip)")
    for model in args.models:
        policy, meta = load_policy(model, cfg)
        ctl = make_controller("nmpc-dnn", cfg, None, policy, meta["input_set"])
        X = obs[:, ctl.index][::50]
        n = X.shape[1]
        grads = []
        for x in X:
            g = np.zeros((3, n))
            for i in range(n):
                e = np.zeros(n)
                e[i] = 1e-3
                g[:, i] = (policy(x + e) - policy(x - e)) / 2e-3
            grads.append(g)
        J = np.median(np.abs(np.array(grads)), axis=0)
        fmt = lambda v: " / ".join(f"{a:.2f}" for a in v)  # noqa: E731
        print(f"{model}: T_int {fmt(np.diag(J[:, 6:9]))}; velocity {fmt(np.diag(J[:, 3:6]))} "
              f"N·m·s/rad; T_intd {fmt(np.diag(J[:, 9:12]))}")


if __name__ == "__main__":
    main()
