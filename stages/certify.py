"""``exo certify``: a stated probability, with a stated confidence, that controllers keep
every run of a distribution within bounds (the statistics: :mod:`exo.report.certify`).

Every certified controller runs on the same draws; the runs fan out like the population
evaluation's (local processes or a Dask cluster, :class:`exo.core.parallel.Executor`) and each
finished run is saved at once, so Ctrl-C keeps it and the same command resumes.  Layout::

    <artifacts>/certify/<key>/          finished artifact (renamed into place whole)
        certificate.json                 the claim per controller, its design, the
                                         distribution, failures with their reproduce
                                         commands, the config's and the model's hashes
        runs.json                        every run: its case and each controller's figures
        manifest.json
    <artifacts>/certify/<key>.partial/   work in progress (kept on interrupt)
        runs/<index>.json                one finished run each, written atomically

The key covers what the evaluation reads, ``certify``, the model's hash (when a learned
controller is certified) and the design (fixed or sequential).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from exo import __version__
from exo.config.names import LEARNED
from exo.config.schema import Case
from exo.core.artifacts import load_json, save_json
from exo.core.errors import ExoError
from exo.core.parallel import Executor
from exo.core.progress import SILENT, Progress
from exo.net.policy import load_policy, model_hash, plant_warning
from exo.pipeline.keys import certify_key
from exo.pipeline.load import ExoConfig, content_hash, resolved_dict
from exo.pipeline.stage_graph import CERTIFY
from exo.report.certify import (
    Design,
    decide,
    draw_case,
    error_bounds,
    failure_reason,
    held_out,
    init_worker,
    reproduce_command,
    run_index,
    schedule,
)

FAILURES_LISTED = 50
"""Failures listed per controller in the certificate (all of them are in runs.json)."""


def design_of(cfg: ExoConfig, until_certified: bool = False) -> Design:
    ce = cfg.certify
    return schedule(ce.epsilon, 1.0 - ce.confidence, ce.max_runs, until_certified)


def _run_path(work: Path, index: int) -> Path:
    return work / "runs" / f"{index:06d}.json"


def _claim(v: dict, design: Design) -> str:
    conf = f"{100 * (1 - design.delta):.4g} %"
    if v["certified"]:
        return (f"P(within bounds) ≥ {1 - design.epsilon:.4g} at confidence {conf} "
                f"({v['failures']} of {v['runs']} runs failed)")
    return (f"not certified: {v['failures']} of {v['runs']} runs failed; the runs support "
            f"P(within bounds) ≥ {v['lower_bound']:.4f} at confidence {conf}")


def _summary(name: str, runs: list[dict], v: dict, design: Design, bounds, config_args,
             model: str | None) -> dict:
    ms = [r["controllers"][name] for r in runs]
    ok = [m for m in ms if m["outcome"] == "ok"]
    rel = np.array([m["relative_tracking_error"] for m in ok]) if ok else None
    failed = [(r, m) for r, m in zip(runs, ms, strict=True) if not m["passed"]]
    return {
        **v, "claim": _claim(v, design), "diverged": len(ms) - len(ok),
        "worst_relative_error": rel.max(axis=0).tolist() if rel is not None else None,
        "mean_relative_error": rel.mean(axis=0).tolist() if rel is not None else None,
        "mean_human_torque_reduction_pct": (
            np.mean([m["human_torque_reduction_pct"] for m in ok], axis=0).tolist()
            if ok else None),
        "failure_list": [{"index": r["index"], "case": r["case"],
                          "reason": failure_reason(m, bounds),
                          "relative_tracking_error": m.get("relative_tracking_error"),
                          "command": reproduce_command(config_args, Case(**r["case"]), name,
                                                       model)}
                         for r, m in failed[:FAILURES_LISTED]],
    }


def run(cfg: ExoConfig, *, model: Path | None = None, until_certified: bool = False,
        config_args: list[str] | None = None, workers: int | None = None,
        executor: str = "local", scheduler: str | None = None, force: bool = False,
        root: Path | None = None, progress: Progress = SILENT) -> tuple[Path, dict]:
    """Certify ``certify.controllers`` (the learned ones: ``model``'s policy) on the
    distribution's draws; return the artifact folder and its manifest (the certificate is
    in ``certificate.json``, :func:`read_certificate`).  ``config_args``: the command-line
    arguments that select this config (``--config FILE``, ``--set``s), put into each
    failure's reproduce command.  An interrupted certificate resumes from its saved runs."""
    ce = cfg.certify
    design = design_of(cfg, until_certified)  # a bad level or cap: one line, before any work
    controllers = list(ce.controllers)
    policy = input_set = m_hash = None
    if set(controllers) & set(LEARNED):
        if model is None:
            raise ExoError("certify.controllers: a learned controller needs a trained model "
                           "(--model FOLDER, or run exo train on this config first)",
                           argument="model")
        policy, meta = load_policy(model, cfg)
        input_set, m_hash = meta["input_set"], model_hash(model)
    config_args = list(config_args or [])
    key = certify_key(cfg, m_hash, design.kind)
    ex = Executor(executor, workers, scheduler)
    with CERTIFY.open(key, root, progress=progress) as stage, ex:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        ex.connect()  # an unreachable scheduler before any work
        work = stage.begin()
        (work / "runs").mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        done: dict[int, dict] = {}
        for path in sorted((work / "runs").glob("*.json")):
            if path.stem.isdigit() and (d := load_json(path)) is not None:
                done[int(path.stem)] = d
        cfg_json = json.dumps(resolved_dict(cfg))
        verdict: dict = {}
        n = 0
        for j, n in enumerate(design.looks, start=1):
            phase = "runs" if design.kind == "fixed" else f"runs, look {j}/{len(design.looks)}"
            todo = [i for i in range(n) if i not in done]
            progress.start(phase, n, n - len(todo))
            for k, (i, data) in enumerate(
                    ex.imap(run_index, todo, init_worker, (cfg_json, policy, input_set)), start=1):
                save_json(_run_path(work, i), data)
                done[i] = data
                progress.advance(n - len(todo) + k)
            # a controller's verdict is frozen at the look that decides it (as valid as any
            # stopping rule, and never undone by runs drawn for another controller)
            still = [c for c in controllers if verdict.get(c, {}).get("state", "open") == "open"]
            verdict.update(decide(design, [done[i] for i in range(n)], still))
            if all(v["state"] != "open" for v in verdict.values()):
                break
        runs = [done[i] for i in range(n)]
        bounds = list(error_bounds(cfg))
        model_s = str(Path(model).resolve()) if m_hash else None  # wherever it is run from
        certificate = {
            "format": 1, "version": __version__, "config_name": cfg.name,
            "config_hash": content_hash(resolved_dict(cfg)), "model": model_s,
            "model_hash": m_hash,
            "warnings": [w for w in [plant_warning(model, cfg)] if w] if m_hash else [],
            "design": design.to_dict(), "seed": ce.seed, "runs": n,
            "distribution": {**ce.model_dump(mode="json", exclude={"controllers"}),
                             "trajectories": held_out(cfg),
                             "control_step": draw_case(cfg, 0).control_step,
                             "error_bounds": bounds, "world": cfg.world is not None},
            "controllers": {name: _summary(name, runs[:verdict[name]["runs"]], verdict[name],
                                           design, bounds, config_args, model_s)
                            for name in controllers},
            **ex.describe(), "wall_time_s": time.perf_counter() - t0,
        }

        def build(tmp: Path) -> dict:
            (tmp / "certificate.json").write_text(json.dumps(certificate, indent=2))
            (tmp / "runs.json").write_text(json.dumps(runs))
            return {"runs": n, "design": design.kind,
                    "certified": [c for c in controllers if verdict[c]["certified"]],
                    "wall_time_s": certificate["wall_time_s"]}

        return stage.folder, stage.publish(build, cfg=cfg,
                                           upstream={"model": m_hash} if m_hash else None)


def read_certificate(folder: Path) -> dict:
    """``certificate.json`` of a certify artifact."""
    return json.loads((Path(folder) / "certificate.json").read_text())
