"""``exo simulate``: one closed-loop case to an HDF5 file, a figure and a summary.

Any controller by name (``simulate.controller``; the learned ones with a trained model), or
the human alone.  Layout under ``<artifacts>/simulate/<hash>/`` (``hash`` covers the
resolved config, a learned controller's model hash and the package version)::

    run.h5        /robot/<series>   closed loop, one row per control step (see below)
                  /alone/<series>   the human alone on the same reference
                  attrs: config (JSON), outcome, reason, controller, kernels
    figure.png    T_int vs T_intd per joint, joint angles, human torque with/without robot
    summary.json  the numbers printed by the CLI
    run.mot       the human's and the exoskeleton's angles as an OpenSim motion
                  (``motion.export_model``'s coordinate names, :func:`exo.motion.files.write_mot`)

Series (arrays of shape (N,) or (N, 3), SI units, joints ankle/knee/hip): ``t``,
``theta_h``, ``dtheta_h``, ``theta_r``, ``dtheta_r``, ``theta_ref``, ``T_int``, ``T_intd``,
``F_int``, ``F_intd``, ``T_R``, ``T_H``, ``d``, ``solver_status``, ``solver_iterations``,
``solver_time``, ``step_time``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from exo.config.names import CONTROLLER_LABELS as LABELS
from exo.config.names import LEARNED
from exo.config.registry import make_controller
from exo.core.errors import ExoError
from exo.evaluate.stability import loop_warnings
from exo.model.chain import JOINTS
from exo.motion.files import write_run_mot
from exo.net.policy import load_policy, model_hash, plant_warning
from exo.nmpc.kernels import kernels_for
from exo.pipeline.load import ExoConfig, resolved_dict
from exo.pipeline.stage_graph import SIMULATE
from exo.report.summaries import case_line
from exo.sim.case import configured_case
from exo.sim.h5io import write_run
from exo.sim.metrics import run_metrics
from exo.sim.simulator import RunResult, simulate

SUMMARY_FORMAT = 7  # bump when summary.json's fields change (3: smoothness, 4: any controller, 5: bounds,
                   # 6: recorded references, run.mot, 7: warnings, the model's path)
NMPC_BASED = ("nmpc", "nmpc+pi")
"""The controllers whose loop the pre-run NMPC check is about."""


def summarize(run: RunResult, alone: RunResult, case=None, cfg: ExoConfig | None = None) -> dict:
    """The run's figures of merit (:func:`exo.sim.metrics.run_metrics`), the joint names, the
    case it ran (``case``: a ``simulate:`` section) with the config's robot, and whether
    it stayed within the population's error bounds (what a certificate run is judged by)."""
    out = {**run_metrics(run, alone), "joints": list(JOINTS)}
    if case is not None:
        d = case.model_dump(mode="json")
        out["case"] = {"mass": d["body"]["mass"], "height": d["body"]["height"],
                       **{k: v for k, v in d.items() if k not in ("body", "controller")}}
    if cfg is not None:
        if "case" in out:
            out["case"]["robot_masses"] = list(cfg.robot.masses)
        bounds = list(cfg.evaluation.population.error_bounds)
        rel = out.get("relative_tracking_error")
        if rel is not None or run.outcome != "ok":
            out["error_bounds"] = bounds
            out["within_bounds"] = bool(run.outcome == "ok" and all(
                r <= b for r, b in zip(rel, bounds, strict=True)))
    return out


def plot_run(run: RunResult, alone: RunResult, path: Path, title: str = "") -> None:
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
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def preflight(cfg: ExoConfig) -> list[str]:
    """Warnings of the pre-run NMPC loop check for this case (only for a controller that
    runs the NMPC)."""
    c = cfg.simulate
    if c.controller not in NMPC_BASED:
        return []
    return loop_warnings(cfg, [(c.body.mass, c.body.height, c.control_step)])


def controller_of(cfg: ExoConfig, kernels, model: Path | None):
    """``simulate.controller`` built for this config (None: the human alone); a learned
    one with the policy of ``model``."""
    name = cfg.simulate.controller
    if name == "none":
        return None
    if name not in LEARNED:
        return make_controller(name, cfg, kernels)
    if model is None:
        raise ExoError(f"simulate.controller: {name} needs a trained model (--model FOLDER, or "
                       "run exo train on this config first)", argument="model")
    policy, meta = load_policy(model, cfg)
    return make_controller(name, cfg, kernels, policy, meta["input_set"])


def run(cfg: ExoConfig, root: Path | None = None, force: bool = False,
        model: Path | None = None) -> tuple[Path, dict]:
    """Simulate ``cfg.simulate`` (a learned controller: ``model``'s); return the artifact
    folder and its manifest (reused when it exists); the figures of merit are in
    ``summary.json``."""
    c = cfg.simulate
    learned = c.controller in LEARNED
    if learned and model is not None:
        load_policy(model, cfg)  # architecture and input set checked before any work
    m_hash = model_hash(model) if learned and model is not None else None
    with SIMULATE.open(SIMULATE.key(cfg, format=SUMMARY_FORMAT, model=m_hash), root) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        kernels = kernels_for(cfg)
        ctl = controller_of(cfg, kernels, model if learned else None)
        stage.begin()
        case = configured_case(cfg, c)
        alone = simulate(case, None, kernels)
        robot = alone if ctl is None else simulate(case, ctl, kernels)
        summary = summarize(robot, alone, c, cfg)
        summary["case"]["duration"] = case.duration  # planned, a diverged run's included
        summary["kernels"] = kernels.mode
        # what the terminal warned about the model, recorded where the figures are
        summary["warnings"] = [w for w in [plant_warning(model, cfg)] if w] if m_hash else []
        if m_hash:
            summary["model"], summary["model_hash"] = str(Path(model).resolve()), m_hash

        def build(tmp: Path) -> dict:
            attrs = {"config": json.dumps(resolved_dict(cfg)), "kernels": kernels.mode}
            if m_hash:
                attrs["model"] = str(model)
            write_run(tmp / "run.h5", {"robot": robot, "alone": alone}, attrs)
            plot_run(robot, alone, tmp / "figure.png",
                     f"{LABELS[c.controller]}: {case_line(summary['case'])}")
            (tmp / "summary.json").write_text(json.dumps(summary, indent=2))
            write_run_mot(tmp / "run.mot", robot, cfg.motion.export_model, c.body.height)
            if m_hash:
                summary["model_hash"] = m_hash
            return {"outcome": robot.outcome, "plant_calls": case.plant_calls,
                    "substep_s": case.substep, "controller": c.controller,
                    **({"model_hash": m_hash} if m_hash else {})}

        return stage.folder, stage.publish(build, cfg=cfg,
                                           upstream={"model": m_hash} if m_hash else None)
