"""``exo evaluate``: the paper's experiment (Section 4) and a robustness sweep.

Runs the unseen case (``evaluation``: 80 kg / 1.90 m, 1.75 s cycle, a held-out trajectory,
the disturbance, 2 ms) for the human alone, NMPC, NMPC-DNN and Hybrid NMPC-DNN-PI in one
process, then the ``evaluation.sweep`` grid.  Layout under ``<artifacts>/evaluate/<key>/``::

    results.h5      /unseen/<controller>/<series>     (series as in ``exo simulate``; the
                                                       hybrid adds O, P, I: its DNN, K_P
                                                       and K_I parts of T_R)
                    /sweep/<i>/<controller>/<series>  attrs: mass, height, cycle_time,
                                                       disturbance_scale
    metrics.json    per controller and joint: RMS(T_int − T_intd), RMS T_intd, human RMS
                    torque and its reduction against the human alone, the hybrid's DNN/P/I
                    RMS parts, compute time per control step (median, p95) measured around
                    each controller's step in this run, the CPU; the sweep's table
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from exo import __version__
from exo.artifacts import atomic_dir, ensure_writable, stage_dir
from exo.config import ExoConfig, content_hash, resolved_dict
from exo.controllers import DnnController, HybridController
from exo.errors import ExoError
from exo.h5io import write_run
from exo.kernels import load_kernels
from exo.metrics import run_metrics
from exo.network import NumpyPolicy, load_model, read_meta
from exo.simulator import JOINTS, NmpcController, make_case, simulate
from stages.bench import cpu_model, ipopt_replay

EVAL_SECTIONS = ("human", "robot", "straps", "nmpc", "hybrid", "disturbance", "simulation",
                 "trajectories", "evaluation")


def model_hash(model: Path) -> str:
    h = hashlib.sha256()
    for name in ("model.json", "model.pt"):
        h.update((model / name).read_bytes())
    return h.hexdigest()[:16]


def evaluate_key(cfg: ExoConfig, model: Path) -> str:
    d = resolved_dict(cfg)
    return content_hash({"config": {k: d[k] for k in EVAL_SECTIONS}, "model": model_hash(model),
                         "version": __version__})


def load_policy(model: Path, cfg: ExoConfig) -> tuple[NumpyPolicy, dict]:
    model = Path(model)
    meta = read_meta(model)
    if meta.get("input_set") != cfg.dnn.inputs:
        raise ExoError(f"{model}: model was trained on input set {meta.get('input_set')!r} but "
                       f"dnn.inputs is {cfg.dnn.inputs!r}; retrain or --set dnn.inputs=...")
    net, _ = load_model(model)  # loads the weights once and checks them against model.json
    return NumpyPolicy({k: v.detach().numpy() for k, v in net.state_dict().items()}, meta), meta


def run(cfg: ExoConfig, *, model: Path, force: bool = False, root: Path | None = None,
        progress: Callable[[str], None] | None = None) -> tuple[Path, dict]:
    """Evaluate the controllers; return the artifact folder and the metrics."""
    model = Path(model)
    policy, meta = load_policy(model, cfg)
    key = evaluate_key(cfg, model)
    final = stage_dir("evaluate", key, root)
    if (final / "metrics.json").is_file() and not force:
        m = json.loads((final / "metrics.json").read_text())
        m["cached"] = True
        return final, m
    ensure_writable(final.parent)
    ev = cfg.evaluation
    n = cfg.nmpc
    kernels = load_kernels(cfg.simulation.substeps, n.prediction_horizon, n.control_horizon, n.solver)
    controllers = {
        "nmpc": lambda: NmpcController(cfg, kernels),
        "nmpc-dnn": lambda: DnnController(policy, meta["input_set"]),
        "hybrid": lambda: HybridController(policy, meta["input_set"], cfg.hybrid,
                                           tuple(cfg.straps.lever_arm)),
    }
    t0 = time.perf_counter()

    def one_case(body, cycle_time, scale, names):
        case = make_case(cfg, mass=body.mass, height=body.height, cycle_time=cycle_time,
                         trajectory=ev.trajectory, control_step=ev.control_step,
                         disturbance=ev.disturbance, n_cycles=ev.n_cycles, disturbance_scale=scale)
        alone = simulate(case, None, kernels)
        runs = {"none": alone}
        for name in names:
            if progress:
                progress(f"{name}: {body.mass:g} kg / {body.height:g} m, {cycle_time:g} s, d×{scale:g}")
            runs[name] = simulate(case, controllers[name](), kernels)
        return runs

    unseen = one_case(ev.body, ev.cycle_time, 1.0, ["nmpc", "nmpc-dnn", "hybrid"])
    metrics: dict = {
        "stage": "evaluate", "key": key, "version": __version__, "cpu": cpu_model(),
        "kernels": kernels.mode, "model": str(model), "model_hash": model_hash(model),
        "joints": list(JOINTS),
        "case": {"mass": ev.body.mass, "height": ev.body.height, "cycle_time": ev.cycle_time,
                 "n_cycles": ev.n_cycles, "trajectory": ev.trajectory,
                 "control_step": ev.control_step, "disturbance": ev.disturbance},
        "controllers": {name: run_metrics(r, unseen["none"]) for name, r in unseen.items()},
    }
    c = metrics["controllers"]
    if "step_time_median_us" in c["nmpc"] and "step_time_median_us" in c["hybrid"]:
        metrics["compute_ratio"] = c["nmpc"]["step_time_median_us"] / c["hybrid"]["step_time_median_us"]
        metrics["compute_reduction_pct"] = 100 * (1 - 1 / metrics["compute_ratio"])
        if ev.ipopt_samples and unseen["nmpc"].n_steps > 1:
            case = make_case(cfg, mass=ev.body.mass, height=ev.body.height,
                             cycle_time=ev.cycle_time, trajectory=ev.trajectory,
                             control_step=ev.control_step)
            times, diff = ipopt_replay(cfg, case, unseen["nmpc"].series, ev.ipopt_samples)
            ip = float(np.median(times) * 1e6)
            metrics["nmpc_ipopt"] = {"samples": len(times), "step_time_median_us": ip,
                                     "step_time_p95_us": float(np.percentile(times, 95) * 1e6),
                                     "max_first_move_diff_Nm": float(np.max(diff))}
            metrics["compute_reduction_vs_ipopt_pct"] = 100 * (
                1 - c["hybrid"]["step_time_median_us"] / ip)
    sweep_rows, sweep_runs = [], []
    sw = ev.sweep
    for body in sw.bodies:
        for tc in sw.cycle_times:
            for scale in sw.disturbance_scales:
                runs = one_case(body, tc, scale, list(sw.controllers))
                sweep_runs.append(({"mass": body.mass, "height": body.height, "cycle_time": tc,
                                    "disturbance_scale": scale}, runs))
                for name in sw.controllers:
                    row = {"mass": body.mass, "height": body.height, "cycle_time": tc,
                           "disturbance_scale": scale, "controller": name,
                           **run_metrics(runs[name], runs["none"])}
                    sweep_rows.append(row)
    metrics["sweep"] = sweep_rows
    metrics["wall_time_s"] = time.perf_counter() - t0
    with atomic_dir(final) as tmp:
        attrs = {"config": json.dumps(resolved_dict(cfg)), "model": str(model)}
        write_run(tmp / "results.h5", {f"unseen/{k}": v for k, v in unseen.items()}, attrs)
        for i, (params, runs) in enumerate(sweep_runs):
            write_run(tmp / "results.h5", {f"sweep/{i}/{k}": v for k, v in runs.items()},
                      {}, mode="a", group_attrs={f"sweep/{i}": params})
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2))
    metrics["cached"] = False
    return final, metrics
