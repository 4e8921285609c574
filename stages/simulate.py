"""``exo simulate``: one closed-loop case to an HDF5 file, a figure and a summary.

Layout under ``<artifacts>/simulate/<hash>/`` (``hash`` covers the resolved config and the
package version)::

    run.h5        /robot/<series>   closed loop, one row per control step (see below)
                  /alone/<series>   the human alone on the same reference
                  attrs: config (JSON), outcome, reason, controller, kernels
    figure.png    T_int vs T_intd per joint, joint angles, human torque with/without robot
    summary.json  the numbers printed by the CLI

Series (arrays of shape (N,) or (N, 3), SI units, joints ankle/knee/hip): ``t``,
``theta_h``, ``dtheta_h``, ``theta_r``, ``dtheta_r``, ``theta_ref``, ``T_int``, ``T_intd``,
``F_int``, ``F_intd``, ``T_R``, ``T_H``, ``d``, ``solver_status``, ``solver_iterations``,
``solver_time``, ``step_time``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from exo.config import ExoConfig, resolved_dict
from exo.controllers import NmpcController
from exo.h5io import write_run
from exo.kernels import load_kernels
from exo.metrics import run_metrics
from exo.model import JOINTS
from exo.pipeline import SIMULATE
from exo.simulator import RunResult, make_case, simulate
from exo.stability import loop_warnings

SUMMARY_FORMAT = 3  # bump when summary.json's fields change (3: smoothness)


def summarize(run: RunResult, alone: RunResult) -> dict:
    """The run's figures of merit (:func:`exo.metrics.run_metrics`) and the joint names."""
    return {**run_metrics(run, alone), "joints": list(JOINTS)}


def plot_run(run: RunResult, alone: RunResult, path: Path) -> None:
    import matplotlib  # heavy: imported only when a figure is drawn

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s, a = run.series, alone.series
    rows = 3 if run.controller != "none" else 2
    fig, ax = plt.subplots(rows, 3, figsize=(13, 3.2 * rows), sharex=True, squeeze=False)
    for j, name in enumerate(JOINTS):
        r = 0
        if run.controller != "none":
            ax[r, j].plot(s["t"], s["T_intd"][:, j], "k--", lw=1.2, label="$T_{int,d}$")
            ax[r, j].plot(s["t"], s["T_int"][:, j], lw=1, label="$T_{int}$")
            ax[r, j].set_title(f"{name}: interaction torque")
            ax[r, j].set_ylabel("N·m")
            r += 1
        ax[r, j].plot(a["t"], np.degrees(a["theta_ref"][:, j]), "k--", lw=1, label="reference")
        ax[r, j].plot(s["t"], np.degrees(s["theta_h"][:, j]), lw=1, label="human")
        if "theta_r" in s:
            ax[r, j].plot(s["t"], np.degrees(s["theta_r"][:, j]), lw=1, label="robot")
        ax[r, j].set_title(f"{name}: joint angle")
        ax[r, j].set_ylabel("deg")
        r += 1
        ax[r, j].plot(a["t"], a["T_H"][:, j], lw=1, label="human alone")
        if run.controller != "none":
            ax[r, j].plot(s["t"], s["T_H"][:, j], lw=1, label="with robot")
        ax[r, j].set_title(f"{name}: human joint torque")
        ax[r, j].set_ylabel("N·m")
        ax[r, j].set_xlabel("t (s)")
    for row in ax:
        row[0].legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def preflight(cfg: ExoConfig) -> list[str]:
    """Warnings of the pre-run NMPC loop check for this case (none for the human alone)."""
    c = cfg.simulate
    if c.controller == "none":
        return []
    return loop_warnings(cfg, [(c.body.mass, c.body.height, c.control_step)])


def run(cfg: ExoConfig, root: Path | None = None, force: bool = False) -> tuple[Path, dict]:
    """Simulate ``cfg.simulate``; return the artifact folder and its manifest (reused when
    it exists); the figures of merit are in ``summary.json``."""
    c = cfg.simulate
    with SIMULATE.open(SIMULATE.key(cfg, format=SUMMARY_FORMAT), root) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        stage.begin()
        n = cfg.nmpc
        case = make_case(cfg, mass=c.body.mass, height=c.body.height, cycle_time=c.cycle_time,
                         trajectory=c.trajectory, control_step=c.control_step,
                         disturbance=c.disturbance, n_cycles=c.n_cycles)
        kernels = load_kernels(cfg.simulation.substeps, n.prediction_horizon, n.control_horizon,
                               n.solver)
        alone = simulate(case, None, kernels)
        robot = alone if c.controller == "none" else simulate(case, NmpcController(cfg, kernels), kernels)
        summary = summarize(robot, alone)
        summary["kernels"] = kernels.mode

        def build(tmp: Path) -> dict:
            attrs = {"config": json.dumps(resolved_dict(cfg)), "kernels": kernels.mode}
            write_run(tmp / "run.h5", {"robot": robot, "alone": alone}, attrs)
            plot_run(robot, alone, tmp / "figure.png")
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
            return {"outcome": robot.outcome, "plant_calls": case.plant_calls,
                    "substep_s": case.substep}

        return stage.folder, stage.publish(build, cfg=cfg)
