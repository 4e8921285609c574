"""The population robustness evaluation (SPEC §9), run by ``exo evaluate``.

Plan: every body of ``evaluation.population`` (heights × BMI, mass = BMI · h²) in two
maps, bodies × cycle time (at ``base_disturbance_scale``) and bodies × disturbance scale
(at ``base_cycle_time``); the cell both maps share is run once.  Every cell is run on
every held-out trajectory (a *task*), and every task runs the human alone and every
controller of ``population.controllers`` on the same case.  Tasks fan out over worker
processes or a Dask cluster (:class:`exo.core.parallel.Executor`); each finished task is
saved as one JSON file under the stage's ``.partial`` folder, so Ctrl-C keeps it and the
same command resumes.

A run is *diverged* when the simulator stopped it (a state left the joint limits or turned
non-finite); its numbers only measure the blow-up, so they never enter an aggregate: every
aggregate says on how many runs and cells it stands, and the diverged ones are listed by
name.  A cell is *stable* for a controller when none of its runs diverged, and *within
bounds* when, besides, every run's RMS(T_int − T_intd) / RMS(T_intd) is within
``error_bounds`` at every joint.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from exo.config.registry import make_controller
from exo.core.artifacts import load_json, save_json
from exo.core.errors import ExoError
from exo.core.parallel import Executor, as_executor
from exo.core.progress import SILENT, Progress
from exo.model.calibration import calibrate, with_base_params
from exo.model.world import active_effects, effect_alone
from exo.nmpc.kernels import kernels_for
from exo.pipeline.load import ExoConfig, validate
from exo.sim.case import make_case
from exo.sim.metrics import run_metrics
from exo.sim.simulator import simulate


@dataclass(frozen=True)
class Cell:
    """One body under one condition."""

    cell: int
    height: float
    bmi: float
    mass: float
    cycle_time: float
    disturbance_scale: float
    maps: tuple[str, ...]  # "cycle", "disturbance" or both


@dataclass(frozen=True)
class Task:
    """One cell on one trajectory."""

    task: int
    cell: int
    trajectory: int
    mass: float
    height: float
    cycle_time: float
    disturbance_scale: float


def plan(cfg: ExoConfig) -> tuple[list[Cell], list[Task]]:
    pop = cfg.evaluation.population
    tr = cfg.trajectories
    tids = pop.trajectories if pop.trajectories is not None else list(
        range(tr.n_train, tr.n_train + tr.n_eval))
    conditions: dict[tuple[float, float], list[str]] = {}
    for tc in pop.cycle_times:
        conditions.setdefault((float(tc), float(pop.base_disturbance_scale)), []).append("cycle")
    for ds in pop.disturbance_scales:
        conditions.setdefault((float(pop.base_cycle_time), float(ds)), []).append("disturbance")
    cells, tasks = [], []
    for h in pop.heights:
        for b in pop.bmi:
            for (tc, ds), maps in conditions.items():
                c = Cell(len(cells), float(h), float(b), round(b * h * h, 3), tc, ds, tuple(maps))
                cells.append(c)
                for tid in tids:
                    tasks.append(Task(len(tasks), c.cell, int(tid), c.mass, c.height, tc, ds))
    return cells, tasks


# -- the worker side --------------------------------------------------------------------

_WORKER: dict = {}


def worker_setup(cfg_json: str, policy, input_set: str | None, names) -> dict:
    """A worker's config, kernels and controllers (``names(cfg)``: which), built once per
    worker process (the population's and the certificate's)."""
    cfg = validate(json.loads(cfg_json))
    kernels = kernels_for(cfg)
    ctls = {name: make_controller(name, cfg, kernels, policy, input_set) for name in names(cfg)}
    return {"cfg": cfg, "kernels": kernels, "controllers": ctls}


def _population_controllers(cfg: ExoConfig):
    return cfg.evaluation.population.controllers


def init_worker(cfg_json: str, policy, input_set: str) -> None:
    """Build the kernels and every population controller once per worker process."""
    _WORKER.update(worker_setup(cfg_json, policy, input_set, _population_controllers))


SMOOTHNESS = ("reversing_moves_pct", "power_above_5hz_pct")  # exo.sim.metrics.smoothness
IN_WORLD = ("relative_assistance_error", "relative_target_error")  # against the true person


def _worst(ok: list[dict], key: str) -> list[float] | None:
    """Per joint, the largest ``key`` over the stable runs (None when none has it)."""
    vals = [m[key] for m in ok if m.get(key) is not None]
    return np.max(vals, axis=0).tolist() if vals else None


def _mean_assistance(ok: list[dict]) -> dict:
    """In a world: the mean relative assistance error over the stable runs, and the mean
    error of the target itself against the true person's (none else)."""
    out = {}
    for key in IN_WORLD:
        vals = [m[key] for m in ok if m.get(key)]
        if vals:
            out[f"mean_{key}"] = np.mean(vals, axis=0).tolist()
    return out


def compact_metrics(run, alone) -> dict:
    """What the population keeps of a run: outcome, relative and absolute RMS tracking
    error and the human torque reduction per joint (null where diverged)."""
    m = run_metrics(run, alone)
    keep = ("outcome", "reason", "steps", "relative_tracking_error", "rms_tracking_error",
            "human_torque_reduction_pct", "guard_fires", "outside_envelope_pct", *SMOOTHNESS,
            *IN_WORLD)
    out = {k: m[k] for k in keep if k in m}
    if run.outcome != "ok":
        for k in ("relative_tracking_error", "rms_tracking_error", "human_torque_reduction_pct",
                  *SMOOTHNESS, *(k for k in IN_WORLD if k in out)):
            out[k] = None
    return out


def calibrated(cfg: ExoConfig, case):
    """``case`` assisting its person as ``exo calibrate`` identifies them, and what the
    calibration measured of itself (the parameters' errors and coverage)."""
    try:
        p = calibrate(cfg, case)
    except ExoError as exc:  # this session cannot be calibrated: the table's person, and why
        return case, {"failed": str(exc)}
    case = replace(case, assisted=with_base_params(case.human, np.asarray(p["base_params"])),
                   sensor_gain=np.asarray(p["sensor_gain"]))
    return case, {"error_pct": p["truth"]["error_pct"],
                  "error_pct_in_cuff_units": p["truth"]["error_pct_in_cuff_units"],
                  "covered_95": p["truth"]["covered_95"],
                  "condition_number": p["condition_number"], "dropped": len(p["dropped"]),
                  "compute_s": p["compute_s"], "manoeuvre_s": p["manoeuvre_s"]}


def run_task(task: Task) -> dict:
    cfg, kernels = _WORKER["cfg"], _WORKER["kernels"]
    pop = cfg.evaluation.population
    case = make_case(cfg, mass=task.mass, height=task.height, cycle_time=task.cycle_time,
                     trajectory=task.trajectory, control_step=cfg.evaluation.control_step,
                     disturbance=task.disturbance_scale > 0, n_cycles=pop.n_cycles,
                     disturbance_scale=task.disturbance_scale)
    out = {"task": task.task, "plant_calls": case.plant_calls, "controllers": {}}
    if pop.calibrate and case.world is not None:  # this session's person, calibrated first
        case, out["calibration"] = calibrated(cfg, case)
    alone = simulate(case, None, kernels)
    for name, ctl in _WORKER["controllers"].items():
        out["controllers"][name] = compact_metrics(simulate(case, ctl, kernels), alone)
    return out


# -- the main process -------------------------------------------------------------------


def _shard(work: Path, task: int) -> Path:
    return work / "population" / f"{task:05d}.json"


def run(cfg: ExoConfig, policy, input_set: str, work: Path,
        executor: Executor | int | None = None, progress: Progress = SILENT,
        phase: str = "population") -> dict:
    """Run (or resume) every task on ``executor`` (a worker count: local processes);
    return the population section of ``metrics.json`` (``phase``: what the progress
    display calls it)."""
    cells, tasks = plan(cfg)
    (work / "population").mkdir(parents=True, exist_ok=True)
    done = {t.task: d for t in tasks if (d := load_json(_shard(work, t.task))) is not None}
    todo = [t for t in tasks if t.task not in done]
    progress.start(phase, len(tasks), len(done))
    cfg_json = json.dumps(cfg.model_dump(mode="json"))
    for task, data in as_executor(executor).imap(run_task, todo, init_worker,
                                                 (cfg_json, policy, input_set)):
        save_json(_shard(work, task.task), data)
        done[task.task] = data
        progress.advance(len(done))
    runs = [{**asdict(t), **done[t.task]} for t in tasks]
    return summarize(cfg, cells, runs)


def summarize(cfg: ExoConfig, cells: list[Cell], runs: list[dict]) -> dict:
    """Per cell and controller: stable, within bounds, worst and mean relative error per
    joint over the stable runs, the diverged runs by name; per controller the envelope."""
    pop = cfg.evaluation.population
    bounds = np.asarray(pop.error_bounds)
    by_cell: dict[int, list[dict]] = {}
    for r in runs:
        by_cell.setdefault(r["cell"], []).append(r)
    out_cells = []
    for c in cells:
        rs = by_cell.get(c.cell, [])
        per = {}
        for name in pop.controllers:
            ms = [(r["trajectory"], r["controllers"][name]) for r in rs]
            ok = [m for _, m in ms if m["outcome"] == "ok"]
            div = [f"trajectory {tid}: {m['reason']}" for tid, m in ms if m["outcome"] != "ok"]
            rel = np.array([m["relative_tracking_error"] for m in ok]) if ok else None
            worst = rel.max(axis=0).tolist() if rel is not None else None
            absolute = (np.array([m["rms_tracking_error"] for m in ok])
                        if ok and all(m.get("rms_tracking_error") is not None for m in ok)
                        else None)
            per[name] = {
                "runs": len(ms), "diverged": len(div), "diverged_runs": div,
                "stable": not div and bool(ms),
                "within_bounds": bool(not div and ms and np.all(np.asarray(worst) <= bounds)),
                "worst_relative_error": worst,
                "mean_relative_error": rel.mean(axis=0).tolist() if rel is not None else None,
                "mean_rms_tracking_error": (absolute.mean(axis=0).tolist()
                                            if absolute is not None else None),
                "guard_fires": sum(m.get("guard_fires", 0) for _, m in ms),
                **({"max_outside_envelope_pct": max(shares)}  # a run of no step has none
                   if (shares := [m["outside_envelope_pct"] for _, m in ms
                                  if "outside_envelope_pct" in m]) else {}),
                "worst_reversing_moves_pct": _worst(ok, "reversing_moves_pct"),
                "worst_power_above_5hz_pct": _worst(ok, "power_above_5hz_pct"),
                **_mean_assistance(ok),
                "mean_human_torque_reduction_pct": (
                    np.mean([m["human_torque_reduction_pct"] for m in ok], axis=0).tolist()
                    if ok else None),
            }
        cell = {**asdict(c), "controllers": per}
        every = [r["calibration"] for r in rs if r.get("calibration")]
        cal = [k for k in every if "failed" not in k]
        if every:  # the calibrations of this cell's runs (evaluation.population.calibrate)
            cell["calibration"] = {
                "runs": len(every), "failed": [k["failed"] for k in every if "failed" in k]}
        if cal:
            cell["calibration"] |= {
                "worst_abs_error_pct": np.max(np.abs([k["error_pct"] for k in cal]), axis=0).tolist(),
                "worst_abs_error_pct_in_cuff_units": np.max(np.abs(
                    [k["error_pct_in_cuff_units"] for k in cal]), axis=0).tolist(),
                "covered_95": np.mean([k["covered_95"] for k in cal], axis=0).tolist(),
                "max_condition_number": max(k["condition_number"] for k in cal),
                "dropped_poses": sum(k["dropped"] for k in cal),
                "max_compute_s": max(k["compute_s"] for k in cal)}
        out_cells.append(cell)
    envelope = {}
    for name in pop.controllers:
        cs = [c["controllers"][name] for c in out_cells]
        stable = [c for c in cs if c["stable"]]
        worst = np.array([c["worst_relative_error"] for c in stable]) if stable else None
        envelope[name] = {
            "cells": len(cs), "stable_cells": len(stable),
            "within_bounds_cells": sum(c["within_bounds"] for c in cs),
            "runs": sum(c["runs"] for c in cs), "diverged_runs": sum(c["diverged"] for c in cs),
            "median_worst_relative_error": (np.median(worst, axis=0).tolist()
                                            if worst is not None else None),
            "max_worst_relative_error": worst.max(axis=0).tolist() if worst is not None else None,
            "guard_fires": sum(c["guard_fires"] for c in cs),
            **({"median_outside_envelope_pct": float(np.median(known)),
                "max_outside_envelope_pct": max(known),
                "cells_outside_envelope": sum(v > 0 for v in known)}
               if (known := [c["max_outside_envelope_pct"] for c in cs
                             if "max_outside_envelope_pct" in c]) else {}),
            **({"median_assistance_error": np.median(
                [c["mean_relative_assistance_error"] for c in stable], axis=0).tolist()}
               if stable and all("mean_relative_assistance_error" in c for c in stable) else {}),
            **{f"max_{key}": _worst([c for c in stable if c.get(key) is not None], key)
               for key in ("worst_reversing_moves_pct", "worst_power_above_5hz_pct")},
        }
    return {"cells": out_cells, "envelope": envelope, "error_bounds": bounds.tolist(),
            "controllers": list(pop.controllers), "tasks": len(runs),
            "goals": goals(out_cells, pop.controllers)}


def goals(cells: list[dict], controllers) -> dict:
    """The population goals, measured: the learned controllers' stability on the
    cells where the NMPC is stable, and the hybrid's mean RMS(T_int − T_intd) over NMPC +
    PI's on every cell both are stable on, per joint (the worst ratio and how many cells
    exceed 1.5)."""
    out: dict = {}
    names = set(controllers)
    if "nmpc" in names:
        base = [c for c in cells if c["controllers"]["nmpc"]["stable"]]
        out["nmpc_stable_cells"] = len(base)
        for name in ("hybrid", "nmpc-dnn"):
            if name in names:
                k = sum(c["controllers"][name]["stable"] for c in base)
                out[f"{name}_stable_where_nmpc_stable"] = k
                out[f"{name}_stable_share_pct"] = 100.0 * k / len(base) if base else None
    for ref, tag in (("nmpc+pi", "nmpc_pi"), ("nmpc", "nmpc")):
        if {"hybrid", ref} <= names:
            out.update(_ratio_goal(cells, ref, f"hybrid_over_{tag}"))
    return out


def _ratio_goal(cells: list[dict], ref: str, tag: str) -> dict:
    """The hybrid's mean RMS(T_int − T_intd) over ``ref``'s on every cell both are stable
    on, per joint: the worst and median ratio and how many cells exceed 1.5."""
    ratios = []
    for c in cells:
        h, p = c["controllers"]["hybrid"], c["controllers"][ref]
        if (h["stable"] and p["stable"] and h.get("mean_rms_tracking_error") is not None
                and p.get("mean_rms_tracking_error") is not None):
            ratios.append(np.asarray(h["mean_rms_tracking_error"])
                          / np.maximum(np.asarray(p["mean_rms_tracking_error"]), 1e-12))
    if not ratios:
        return {}
    r = np.array(ratios)
    return {f"{tag}_cells": len(r), f"{tag}_worst": r.max(axis=0).tolist(),
            f"{tag}_median": np.median(r, axis=0).tolist(),
            f"{tag}_cells_above_1_5": int(np.sum(np.any(r > 1.5, axis=1)))}


# -- in a world: the ideal population and each effect alone (world.study) ----------------


def study_config(cfg: ExoConfig, world) -> ExoConfig:
    """``cfg`` in ``world`` (None: the ideal one) on the study's cells: every height × BMI
    of ``world.study`` at its one cycle time and disturbance scale."""
    st = cfg.world.study
    pop = cfg.evaluation.population.model_copy(update={
        "heights": list(st.heights), "bmi": list(st.bmi), "cycle_times": [st.cycle_time],
        "disturbance_scales": [st.disturbance_scale], "base_cycle_time": st.cycle_time,
        "base_disturbance_scale": st.disturbance_scale})
    ev = cfg.evaluation.model_copy(update={"population": pop})
    return cfg.model_copy(update={"world": world, "evaluation": ev})


def world_study(cfg: ExoConfig, policy, input_set: str, work: Path,
                executor: Executor | int | None = None, progress: Progress = SILENT) -> dict:
    """What ``exo evaluate`` adds in a world (``world.study``): the whole population in
    the ideal world (``ideal``), and on the study's cells the ideal world, every effect of
    the world alone (:func:`exo.model.world.effect_alone`) and all of them (``sensitivity``:
    per row and controller, the cells stable and within bounds and the worst error).  Each
    part resumes from its own saved tasks."""
    st = cfg.world.study
    out: dict = {"effects": active_effects(cfg.world)}
    if st.ideal_population:
        out["ideal"] = run(cfg.model_copy(update={"world": None}), policy, input_set,
                           work / "ideal", executor, progress, "population, ideal world")
    if st.sensitivity:
        rows = {"ideal world": None, **{e: effect_alone(cfg.world, e) for e in out["effects"]},
                "all together": cfg.world}
        table = {}
        for i, (label, world) in enumerate(rows.items()):
            res = run(study_config(cfg, world), policy, input_set, work / f"sensitivity-{i}",
                      executor, progress, f"sensitivity: {label}")
            table[label] = {name: {k: e[k] for k in ("cells", "stable_cells", "within_bounds_cells",
                                                     "max_worst_relative_error")}
                            for name, e in res["envelope"].items()}
        out["sensitivity"] = {"cells": len(st.heights) * len(st.bmi),
                              "cycle_time": st.cycle_time,
                              "disturbance_scale": st.disturbance_scale, "rows": table}
    return out
