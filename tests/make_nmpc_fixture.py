"""Write tests/data/nmpc_states.npz: the NMPC's inputs at every solve of closed-loop runs
(hard cases: heavy, light and tall bodies, every control step, up to 3x the disturbance,
initial offsets, the move bound active on most of their states) and of the paper's unseen
case, each with its warm start and the first move the solver gave.  tests/test_nmpc.py
re-solves them and holds the first move to 1e-9 N·m: a faster solver must give today's
solutions.  Run it only to re-baseline on purpose: ``.venv/bin/python tests/make_nmpc_fixture.py``
(it made the file with the solver whose Jacobian was CasADi's forward mode through the
whole prediction)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from exo.hybrid.expert import NmpcController
from exo.native.layout import NMPC_STEP
from exo.nmpc.solver import GaussNewtonSolver
from exo.pipeline.load import load_config
from exo.sim.case import make_case
from exo.sim.simulator import simulate

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "tests" / "data" / "nmpc_states.npz"
CASES = (  # mass kg, height m, control step s, disturbance scale, offset deg, duration s
    (120.0, 2.00, 0.008, 3.0, 6.0, 1.5),
    (50.0, 1.45, 0.004, 1.0, -6.0, 1.5),
    (90.0, 1.80, 0.002, 2.0, 6.0, 1.0),
)
UNSEEN_EVERY = 3  # the unseen case's states: every third solve of the whole run


def record(cfg, case, every: int = 1) -> dict[str, np.ndarray]:
    """Every ``every``-th solve of one closed-loop run in the Python loop: the step buffer
    after the solve's estimate update, the warm start and the result."""
    steps, z0s, u0s, zs, iters = [], [], [], [], []
    original = GaussNewtonSolver.solve

    def spy(self, *a, **kw):
        z0 = self._z.copy()
        z0[:-3], z0[-3:] = self._z[3:], 0.0  # the shift solve() makes
        res = original(self, *a, **kw)
        steps.append(self._step.copy())
        z0s.append(z0)
        u0s.append(res.u)
        zs.append(res.z)
        iters.append(res.iterations)
        return res

    GaussNewtonSolver.solve = spy
    try:
        run = simulate(case, NmpcController.from_config(cfg), engine="python")
    finally:
        GaussNewtonSolver.solve = original
    assert run.outcome == "ok", run.outcome
    sel = slice(None, None, every)
    return {"step": np.array(steps)[sel], "z0": np.array(z0s)[sel], "u0": np.array(u0s)[sel],
            "z": np.array(zs)[sel], "iterations": np.array(iters)[sel]}


def fixture_states(cfg) -> dict[str, np.ndarray]:
    out: dict[str, list] = {"step": [], "z0": [], "u0": [], "z": [], "iterations": [],
                            "h": [], "body": []}
    e = cfg.evaluation
    unseen = make_case(cfg, mass=e.body.mass, height=e.body.height, cycle_time=e.cycle_time,
                       trajectory=e.trajectory, control_step=e.control_step, disturbance=True,
                       n_cycles=e.n_cycles)
    runs = [(unseen, UNSEEN_EVERY)]
    for mass, height, h, scale, offset, duration in CASES:
        case = make_case(cfg, mass=mass, height=height, cycle_time=1.25, trajectory=3,
                         control_step=h, disturbance=True, disturbance_scale=scale)
        case = dataclasses.replace(case, duration=duration,
                                   robot_offset=np.full(3, np.radians(offset)))
        runs.append((case, 1))
    for case, every in runs:
        rec = record(cfg, case, every)
        n = len(rec["u0"])
        for k, v in rec.items():
            out[k].append(v)
        out["h"].append(np.full(n, case.control_step))
        out["body"].append(np.tile(case.body, (n, 1)))
    return {k: np.concatenate(v) for k, v in out.items()}


if __name__ == "__main__":
    cfg = load_config(REPO / "configs" / "paper.yaml")
    states = fixture_states(cfg)
    assert states["step"].shape[1] == NMPC_STEP.total
    np.savez_compressed(OUT, **states)
    du_max = cfg.nmpc.du_max
    active = np.any(np.isclose(np.abs(states["z"]), du_max, rtol=0, atol=1e-9), axis=1)
    print(f"wrote {OUT}: {len(states['u0'])} states, the move bound active on {active.sum()}")
