"""The model-based controllers side by side on six bodies of the population (docs/controllers.md).

Runs each controller that needs no trained model on the corners and the middle of the
population (height 1.45–2.00 m × BMI 18–35, plus 1.75 m / BMI 25 and the paper's unseen 80 kg
/ 1.90 m), one 1.75 s squat of held-out trajectory 25 with the disturbance, at 2 ms, and
prints per controller the worst RMS(T_int − T_intd) / RMS T_intd per joint, the largest share
of T_R's power above 5 Hz and how many bodies are within the population's bounds.

    .venv/bin/python docs/baselines.py [--config configs/paper.yaml] [NAME ...]
"""

from __future__ import annotations

import argparse

import numpy as np

from exo.config.registry import make_controller
from exo.pipeline.load import load_config
from exo.sim.case import make_case
from exo.sim.metrics import run_metrics
from exo.sim.simulator import simulate

BODIES = ((1.45, 18.0), (1.45, 35.0), (2.00, 18.0), (2.00, 35.0), (1.75, 25.0), (1.90, 80 / 1.9**2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/paper.yaml")
    ap.add_argument("names", nargs="*", default=["nmpc", "nmpc+pi", "pi", "lqr", "ff"])
    args = ap.parse_args()
    cfg = load_config(args.config)
    bounds = np.asarray(cfg.evaluation.population.error_bounds)
    print("| controller | worst relative error ankle / knee / hip | max power above 5 Hz | "
          "bodies within bounds |\n|---|---|---|---|")
    for name in args.names:
        worst, hf, within, diverged = np.zeros(3), 0.0, 0, 0
        for height, bmi in BODIES:
            case = make_case(cfg, mass=bmi * height**2, height=height, cycle_time=1.75,
                             trajectory=25, control_step=0.002, disturbance=True)
            run = simulate(case, make_controller(name, cfg, None))
            if run.outcome != "ok":
                diverged += 1
                continue
            m = run_metrics(run, simulate(case, None))
            rel = np.asarray(m["relative_tracking_error"])
            worst = np.maximum(worst, rel)
            hf = max(hf, max(m["power_above_5hz_pct"]))
            within += bool(np.all(rel <= bounds))
        note = f" ({diverged} diverged)" if diverged else ""
        print(f"| {name} | {' / '.join(f'{v:.3f}' for v in worst)} | {hf:.1f} % | "
              f"{within} / {len(BODIES)}{note} |")


if __name__ == "__main__":
    main()
