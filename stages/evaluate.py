"""``exo evaluate``: the paper's experiment (Section 4) and the population (SPEC §9).

Runs the unseen case (``evaluation``: 80 kg / 1.90 m, 1.75 s cycle, a held-out trajectory,
the disturbance, 2 ms) for the human alone, NMPC, NMPC + PI, PI alone, NMPC-DNN and Hybrid
NMPC-DNN-PI in one process, then the population (:mod:`exo.evaluate.population`) over worker
processes.  Layout under ``<artifacts>/evaluate/<key>/``::

    results.h5      /unseen/<controller>/<series>     (series as in ``exo simulate``; the
                                                       hybrid and NMPC + PI add O, P, I:
                                                       their base, K_P and K_I parts of T_R)
                    /recorded/<i>/<controller>/<series>  each ``evaluation.recorded`` squat
    unseen/<controller>.mot, recorded/<i>/<controller>.mot
                    the human's and the exoskeleton's angles as OpenSim motions
    metrics.json    per controller and joint: RMS(T_int − T_intd), RMS T_intd, human RMS
                    torque and its reduction against the human alone, the hybrid's DNN/P/I
                    RMS parts, compute time per control step (median, p95) measured around
                    each controller's step in this run, the CPU; ``population``: every
                    cell per controller (stable, within bounds, worst and mean relative
                    error, diverged runs by name) and the envelope per controller;
                    ``recorded``: per recorded squat its file, cycle, body, duration and
                    every controller's figures (as the unseen case's);
                    ``world`` (in a world, exo.evaluate.population.world_study): the population in
                    the ideal world, and each effect alone on a few cells; ``margins``
                    with ``world.study.margins`` (exo.evaluate.margins)
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from exo import __version__
from exo.config.names import EVALUATED, LEARNED
from exo.config.registry import make_controller
from exo.core.errors import ExoError
from exo.core.machine import cpu_model
from exo.core.parallel import Executor
from exo.core.progress import SILENT, Progress
from exo.evaluate import population
from exo.evaluate.margins import margins_study
from exo.evaluate.stability import loop_warnings
from exo.model.chain import JOINTS
from exo.motion.files import write_run_mot
from exo.motion.recorded import reference_spec
from exo.net.policy import load_policy, model_hash, plant_warning
from exo.nmpc.kernels import kernels_for
from exo.nmpc.solver import ipopt_replay, loosest_ipopt_tol
from exo.pipeline.keys import evaluate_key
from exo.pipeline.load import ExoConfig, resolved_dict
from exo.pipeline.stage_graph import EVALUATE
from exo.sim.case import make_case
from exo.sim.h5io import write_run
from exo.sim.metrics import run_metrics
from exo.sim.simulator import simulate

ONLY = (None, "unseen", "population")
"""What ``exo evaluate --only`` may run alone (None: both)."""


def preflight(cfg: ExoConfig) -> list[str]:
    """Warnings of the pre-run loop check for every body and step this stage simulates."""
    ev = cfg.evaluation
    conds = [(ev.body.mass, ev.body.height, ev.control_step)]
    conds += [(c.mass, c.height, ev.control_step) for c in population.plan(cfg)[0]]
    return loop_warnings(cfg, conds)


def evaluated(cfg: ExoConfig) -> tuple[str, ...]:
    """The controllers of the unseen case and the recorded squats: ``evaluation.controllers``,
    or every one evaluated by default (:data:`exo.config.names.EVALUATED`)."""
    chosen = cfg.evaluation.controllers
    return tuple(chosen) if chosen is not None else EVALUATED


def needs_model(cfg: ExoConfig, only: str | None = None) -> bool:
    """Whether the parts ``only`` runs evaluate a learned controller (the unseen case and the
    recorded squats: :func:`evaluated`; the population: ``evaluation.population.controllers``;
    in a world its study too).  Without one, no model is read: ``exo evaluate --only
    population`` of NMPC and NMPC + PI needs no trained model."""
    names = set(evaluated(cfg)) if only != "population" else set()
    if only != "unseen":
        names |= set(cfg.evaluation.population.controllers)
    return bool(names & set(LEARNED))


def _unseen_case(cfg: ExoConfig, policy, input_set: str, kernels, progress: Progress) -> dict:
    ev = cfg.evaluation
    case = make_case(cfg, mass=ev.body.mass, height=ev.body.height, cycle_time=ev.cycle_time,
                     trajectory=ev.trajectory, control_step=ev.control_step,
                     disturbance=ev.disturbance, n_cycles=ev.n_cycles)
    progress.start("unseen case", len(evaluated(cfg)) + 1)
    runs = {"none": simulate(case, None, kernels)}
    progress.advance(1)
    for name in evaluated(cfg):
        runs[name] = simulate(case, make_controller(name, cfg, kernels, policy, input_set),
                              kernels)
        progress.advance(len(runs))
    return runs


def _recorded_cases(cfg: ExoConfig, policy, input_set: str, kernels,
                    progress: Progress) -> list[tuple[dict, dict]]:
    """Every ``evaluation.recorded`` squat for the human alone and every controller, at the
    evaluation's control step and disturbance: (its description, its runs by controller)."""
    ev = cfg.evaluation
    out = []
    if ev.recorded:
        progress.start("recorded squats", len(ev.recorded) * (len(evaluated(cfg)) + 1))
    done = 0  # advance() takes the count done so far, which reaches the total
    for e in ev.recorded:
        spec = reference_spec(e)
        case = make_case(cfg, mass=e.body.mass, height=e.body.height, cycle_time=1.0,
                         trajectory=0, control_step=ev.control_step,
                         disturbance=ev.disturbance, recorded=spec)
        runs = {"none": simulate(case, None, kernels)}
        done += 1
        progress.advance(done)
        for name in evaluated(cfg):
            runs[name] = simulate(case, make_controller(name, cfg, kernels, policy, input_set),
                                  kernels)
            done += 1
            progress.advance(done)
        out.append(({"reference": spec, "file": e.file, "cycle": e.cycle,
                     "mass": e.body.mass, "height": e.body.height, "duration": case.duration,
                     "control_step": ev.control_step, "disturbance": ev.disturbance}, runs))
    return out


def _timing(cfg: ExoConfig, unseen: dict, c: dict) -> dict:
    """NMPC-vs-hybrid compute figures of the unseen case, and IPOPT on the NMPC's states."""
    ev = cfg.evaluation
    out: dict = {}
    if "step_time_median_us" not in c.get("nmpc", {}) or "step_time_median_us" not in c.get("hybrid", {}):
        return out
    out["compute_ratio"] = c["nmpc"]["step_time_median_us"] / c["hybrid"]["step_time_median_us"]
    out["compute_reduction_pct"] = 100 * (1 - 1 / out["compute_ratio"])
    if ev.ipopt_samples and unseen["nmpc"].n_steps > 1:
        case = make_case(cfg, mass=ev.body.mass, height=ev.body.height,
                         cycle_time=ev.cycle_time, trajectory=ev.trajectory,
                         control_step=ev.control_step)
        series = unseen["nmpc"].series
        if cfg.world is not None:  # the NMPC solved at what it sensed
            series = {**series, "theta_r": series["theta_r_s"], "dtheta_r": series["dtheta_r_s"],
                      "T_int": series["T_int_s"]}
        times, diff = ipopt_replay(cfg, case, series, ev.ipopt_samples)
        ip = float(np.median(times) * 1e6)
        out["nmpc_ipopt"] = {"samples": len(times), "step_time_median_us": ip,
                             "step_time_p95_us": float(np.percentile(times, 95) * 1e6),
                             # in a world with a delay the NMPC solved at a carried state
                             # the replay does not rebuild: its timing only
                             "max_first_move_diff_Nm": (float(np.max(diff)) if cfg.world is None
                                                        else None)}
        out["compute_reduction_vs_ipopt_pct"] = 100 * (
            1 - c["hybrid"]["step_time_median_us"] / ip)
        if cfg.world is None:  # a fair reference: warm-started, at the loosest tolerance
            # whose first move agrees with the NMPC's to 1e-6 N·m (found on 30 states)
            tol, _ = loosest_ipopt_tol(cfg, case, series, min(30, ev.ipopt_samples))
            times, diff = ipopt_replay(cfg, case, series, ev.ipopt_samples, tol=tol, warm=True)
            ipw = float(np.median(times) * 1e6)
            out["nmpc_ipopt_warm"] = {"samples": len(times), "tol": tol, "step_time_median_us": ipw,
                                      "step_time_p95_us": float(np.percentile(times, 95) * 1e6),
                                      "max_first_move_diff_Nm": float(np.max(diff))}
            out["compute_reduction_vs_ipopt_warm_pct"] = 100 * (
                1 - c["hybrid"]["step_time_median_us"] / ipw)
    return out


def run(cfg: ExoConfig, *, model: Path | None, force: bool = False, root: Path | None = None,
        workers: int | None = None, executor: str = "local", scheduler: str | None = None,
        only: str | None = None, progress: Progress = SILENT) -> tuple[Path, dict]:
    """Evaluate the controllers on the unseen case and the population (its tasks on
    ``executor``: local processes or a Dask cluster); return the artifact folder and its
    manifest (the figures are in ``metrics.json``, :func:`read_metrics`).  ``only``:
    ``"unseen"`` or ``"population"`` runs that part alone (an artifact of its own, which
    the report does not read).  An interrupted population resumes from its saved tasks."""
    if only not in ONLY:
        raise ExoError(f"only: must be unseen or population (got {only!r})", argument="only")
    if model is None and needs_model(cfg, only):
        raise ExoError("model: a learned controller is evaluated and no model was given",
                       argument="model")
    model = Path(model) if model is not None else None
    policy, meta = load_policy(model, cfg) if model is not None else (None, {"input_set": None})
    key = evaluate_key(cfg, model, only)
    ex = Executor(executor, workers, scheduler)
    with EVALUATE.open(key, root, progress=progress) as stage, ex:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        ex.connect()  # an unreachable scheduler before any work
        work = stage.begin()
        ev = cfg.evaluation
        kernels = kernels_for(cfg)
        t0 = time.perf_counter()
        unseen = (_unseen_case(cfg, policy, meta["input_set"], kernels, progress)
                  if only != "population" else {})
        recorded = (_recorded_cases(cfg, policy, meta["input_set"], kernels, progress)
                    if only != "population" else [])
        metrics: dict = {
            "stage": "evaluate", "key": key, "version": __version__, "cpu": cpu_model(),
            "config_name": cfg.name,
            "kernels": kernels.mode, "model": str(model.resolve()) if model else None,
            "model_hash": model_hash(model) if model else None,
            "warnings": [w for w in [plant_warning(model, cfg)] if w] if model else [],
            "joints": list(JOINTS),
            "case": {"mass": ev.body.mass, "height": ev.body.height, "cycle_time": ev.cycle_time,
                     "n_cycles": ev.n_cycles, "trajectory": ev.trajectory,
                     "control_step": ev.control_step, "disturbance": ev.disturbance},
            "only": only,
        }
        if unseen:
            metrics["controllers"] = {name: run_metrics(r, unseen["none"])
                                      for name, r in unseen.items()}
            metrics.update(_timing(cfg, unseen, metrics["controllers"]))
        if recorded:
            metrics["recorded"] = [{**d, "controllers": {name: run_metrics(r, runs["none"])
                                                         for name, r in runs.items()}}
                                   for d, runs in recorded]
        if only != "unseen":  # finished tasks of this very key stay valid under --force
            metrics["population"] = population.run(cfg, policy, meta["input_set"], work, ex,
                                                   progress)
        if cfg.world is not None and only is None:  # the ideal world, each effect alone
            metrics["world"] = population.world_study(cfg, policy, meta["input_set"], work,
                                                      ex, progress)
            if cfg.world.study.margins:  # the hardest delay, lag and straps each still holds
                metrics["world"]["margins"] = margins_study(cfg, policy, meta["input_set"],
                                                            work, ex, progress)
        metrics["wall_time_s"] = time.perf_counter() - t0

        def build(tmp: Path) -> dict:
            attrs = {"config": json.dumps(resolved_dict(cfg)), "model": str(model)}
            if unseen:
                groups = {f"unseen/{k}": v for k, v in unseen.items()}
                groups.update({f"recorded/{i}/{k}": v for i, (_, runs) in enumerate(recorded)
                               for k, v in runs.items()})
                write_run(tmp / "results.h5", groups, attrs)
                for k, r in unseen.items():
                    _mot(tmp / "unseen" / f"{k}.mot", r, cfg, ev.body.height)
                for i, (d, runs) in enumerate(recorded):
                    for k, r in runs.items():
                        _mot(tmp / "recorded" / str(i) / f"{k}.mot", r, cfg, d["height"])
            (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2))
            return {"model": str(model), "wall_time_s": metrics["wall_time_s"], "only": only,
                    "population_tasks": metrics.get("population", {}).get("tasks", 0),
                    **({"warnings": metrics["warnings"]} if metrics["warnings"] else {})}

        return stage.folder, stage.publish(build, cfg=cfg, upstream={"model": model_hash(model)}
                                           if model else None)


def _mot(path: Path, run, cfg: ExoConfig, height: float) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_run_mot(path, run, cfg.motion.export_model, height)


def read_metrics(folder: Path) -> dict:
    """``metrics.json`` of an evaluate artifact."""
    return json.loads((Path(folder) / "metrics.json").read_text())
