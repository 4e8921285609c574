"""Write tests/data/ideal_runs.npz: short closed-loop runs of NMPC, NMPC + PI and a hybrid
on one case of the paper config, as the code computed them before the world model existed.
tests/test_world.py checks that the default (no ``world:``) still gives them bit for bit.
Run it only to re-baseline on purpose: ``.venv/bin/python tests/make_ideal_fixture.py``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from exo.config.registry import make_controller
from exo.net.network import build_mlp
from exo.net.policy import NumpyPolicy
from exo.pipeline.load import load_config
from exo.sim.case import make_case
from exo.sim.simulator import simulate

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "tests" / "data" / "ideal_runs.npz"
CONTROLLERS = ("nmpc", "nmpc+pi", "hybrid")
KEYS = ("T_R", "theta_r", "dtheta_r", "T_int", "T_intd", "T_H")


def fixture_policy() -> NumpyPolicy:
    """A fixed small-output network: the hybrid's PI does the tracking, the net perturbs it."""
    torch.manual_seed(7)
    net = build_mlp(12, [50, 50, 50], 3)
    state = {k: v.detach().numpy().astype(np.float64) for k, v in net.state_dict().items()}
    meta = {"input_scaler": {"lo": [-3.0] * 6 + [-150.0] * 6, "hi": [3.0] * 6 + [150.0] * 6},
            "output_scaler": {"lo": [-2.0, -2.0, -2.0], "hi": [2.0, 2.0, 2.0]}}
    return NumpyPolicy(state, meta)


def fixture_case(cfg):
    e = cfg.evaluation
    case = make_case(cfg, mass=e.body.mass, height=e.body.height, cycle_time=e.cycle_time,
                     trajectory=e.trajectory, control_step=e.control_step, disturbance=True)
    return dataclasses.replace(case, duration=0.6)


def fixture_runs(cfg) -> dict[str, np.ndarray]:
    case = fixture_case(cfg)
    pol = fixture_policy()
    out = {}
    for name in CONTROLLERS:
        ctl = make_controller(name, cfg, None, pol, "paper")
        run = simulate(case, ctl)
        for k in KEYS:
            out[f"{name}/{k}"] = run.series[k]
    return out


if __name__ == "__main__":
    runs = fixture_runs(load_config(REPO / "configs" / "paper.yaml"))
    np.savez_compressed(OUT, **runs)
    print(f"wrote {OUT} ({len(runs)} arrays)")
