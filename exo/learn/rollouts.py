"""Closed-loop rollouts into a dataset: parallel, resumable, cached (gen-data and DAgger).

Rollouts fan out to worker processes (``local``: multiprocessing, one per core by default;
``dask``: a Dask distributed cluster), each of which builds the compiled NMPC once and keeps
it.  Only the main process writes files: one shard per finished rollout in the artifact's
``.partial`` folder (kept on interrupt), then the whole dataset (:mod:`exo.data.dataset`)::

    <artifacts>/<stage>/<key>/             finished artifact (renamed into place whole)
        dataset.h5
        manifest.json                       resolved config, code version, plan hash,
                                            counts, content hash, wall time
    <artifacts>/<stage>/<key>.partial/     work in progress (kept on interrupt)
        runs/<run_id>.npz                   one finished rollout each, written atomically
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo.config.registry import make_controller
from exo.core.parallel import Executor, as_executor
from exo.core.progress import SILENT, Progress
from exo.data.dataset import SAMPLE_BYTES, ShardFile, rollout_samples, write_dataset
from exo.data.plan import RunSpec, check_plan, plan, plan_hash
from exo.hybrid.expert import NmpcController
from exo.hybrid.labels import ExpertLabels
from exo.motion.recorded import preload, recorded_references
from exo.nmpc.kernels import kernels_for
from exo.pipeline.keys import data_key
from exo.pipeline.load import ExoConfig, Guard, resolved_dict, validate
from exo.pipeline.stage import CachedStage
from exo.pipeline.stage_graph import GEN_DATA
from exo.sim.case import make_case
from exo.sim.simulator import simulate

# -- the worker side --------------------------------------------------------------------

_WORKER: dict = {}


@dataclass(frozen=True)
class Learner:
    """A learned controller that drives the rollouts while the expert only labels (DAgger)."""

    controller: str  # "nmpc-dnn" or "hybrid"
    policy: object  # exo.net.policy.NumpyPolicy
    input_set: str
    key: str  # the model's hash: identifies the learner across processes


def _worker_controller(cfg_json: str, learner: Learner | None = None):
    """Config, controller and kernels of this process, built once per config: the expert
    (``dataset.expert``), or the learner with the expert labelling every state it
    visits."""
    if _WORKER.get("key") != (cfg_json, learner.key if learner else None):
        cfg = validate(json.loads(cfg_json))
        kernels = kernels_for(cfg)
        ctl = (NmpcController.from_config(cfg, kernels) if cfg.dataset.expert == "nmpc"
               else make_controller(cfg.dataset.expert, cfg, kernels))
        if learner is not None:  # unguarded: DAgger wants the states the learner reaches
            bare = cfg.model_copy(update={"guard": Guard()})
            ctl = ExpertLabels(make_controller(learner.controller, bare, kernels,
                                               learner.policy, learner.input_set), ctl)
        _WORKER.update(key=(cfg_json, learner.key if learner else None), cfg=cfg, ctl=ctl,
                       kernels=kernels)
    return _WORKER["cfg"], _WORKER["ctl"]


def init_worker(cfg_json: str, learner: Learner | None = None, recorded: dict | None = None) -> None:
    """Per-worker setup: build (or load) the compiled solver before the first task and
    keep what the rollouts of this call share; ``recorded``: the plan's recorded squats,
    resolved where the plan was made (:func:`exo.motion.recorded.preload`), so a worker on another
    machine never reads a motion file."""
    if recorded:
        preload(recorded)
    _worker_controller(cfg_json, learner)
    _WORKER["call"] = (cfg_json, learner)


def run_case(cfg: ExoConfig, spec: RunSpec):
    """The simulator case of one planned rollout (its disturbance and initial offset)."""
    case = make_case(cfg, mass=spec.mass, height=spec.height, cycle_time=spec.cycle_time,
                     trajectory=spec.trajectory, control_step=spec.control_step,
                     disturbance=spec.disturbance_scale > 0, n_cycles=cfg.dataset.cycles_per_run,
                     disturbance_scale=spec.disturbance_scale,
                     disturbance_phase=spec.disturbance_phase, world_tag=f"seed {spec.seed}",
                     recorded=spec.recorded or None)
    a = cfg.dataset.initial_offset_deg
    if a > 0:
        offset = np.random.default_rng(spec.seed).uniform(-a, a, 3)
        case = dataclasses.replace(case, robot_offset=np.radians(offset))
    return case


def rollout(spec: RunSpec) -> dict:
    """Run one planned rollout of this worker's call (:func:`init_worker`) and return its
    samples and outcome (no files written).  With a learner, the learner drives and the
    targets are the expert's labels."""
    cfg_json, learner = _WORKER["call"]
    cfg, ctl = _worker_controller(cfg_json, learner)
    run = simulate(run_case(cfg, spec), ctl, _WORKER["kernels"])
    labels = ctl.labels if learner is not None else None
    return rollout_samples(run.series, run.n_steps, spec, run.outcome, run.reason, labels)


# -- the main process -------------------------------------------------------------------


def _shard_path(work: Path, run_id: int) -> Path:
    return work / "runs" / f"{run_id:06d}.npz"


def _save_shard(work: Path, run_id: int, data: dict) -> None:
    final = _shard_path(work, run_id)
    tmp = final.with_name(final.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez(fh, **data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, final)


def _load_shard(work: Path, run_id: int) -> dict | None:
    path = _shard_path(work, run_id)
    if not path.is_file():
        return None
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError):
        path.unlink(missing_ok=True)  # a damaged shard is simply recomputed
        return None


def build_dataset(stage: CachedStage, cfg: ExoConfig, specs: list[RunSpec], *,
                  upstream: dict | None = None, learner: Learner | None = None,
                  executor: Executor | int | None = None, force: bool = False,
                  progress: Progress = SILENT) -> tuple[Path, dict]:
    """Roll ``specs`` out (the expert, or ``learner`` labelled by it), in parallel and
    resumable, into ``stage``'s ``dataset.h5``; the shared body of gen-data and of every
    DAgger round; ``progress`` gets the phase ``rollouts`` (runs, the resumed ones done)
    with the ``samples`` so far.  Before any rollout, the disk must hold the shards still
    to come and the dataset file (uncompressed sizes: an upper bound)."""
    with stage:  # one process builds this artifact at a time (exo.pipeline.stage)
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        ex = as_executor(executor)
        # every check that can fail comes before anything on disk is touched
        ex.connect()
        work = stage.begin()
        # Finished rollouts of this very key are valid whatever the flags (CachedStage.work).
        (work / "runs").mkdir(parents=True, exist_ok=True)
        cfg_json = json.dumps(resolved_dict(cfg))
        p_hash = plan_hash(specs)
        (work / "plan.json").write_text(json.dumps({"plan_hash": p_hash, "runs": len(specs)}))

        # the finished shards stay on disk (ShardFile): memory does not grow with the runs
        shards: dict[int, ShardFile] = {}
        todo = []
        done_samples = 0
        for s in specs:
            d = _load_shard(work, s.run_id)  # read whole once: a damaged one is redone
            if d is None:
                todo.append(s)
            else:
                shards[s.run_id] = ShardFile(_shard_path(work, s.run_id))
                done_samples += len(d["t"])
            del d
        to_come = sum(s.n_samples for s in todo) + sum(s.n_samples for s in specs)
        stage.require_space(SAMPLE_BYTES * to_come,
                            f"{len(todo)} rollouts and their dataset ({to_come:,} samples)")
        progress.start("rollouts", len(specs), len(shards))
        t0 = time.perf_counter()
        resumed_samples = done_samples
        recorded = recorded_references(cfg, todo)
        for spec, data in ex.imap(rollout, todo, init_worker, (cfg_json, learner, recorded)):
            _save_shard(work, spec.run_id, data)
            shards[spec.run_id] = ShardFile(_shard_path(work, spec.run_id))
            done_samples += len(data["t"])
            del data
            progress.advance(len(shards), samples=done_samples)
        gen_wall = time.perf_counter() - t0

        def build(tmp: Path) -> dict:
            expert = cfg.dataset.expert
            driver = expert if learner is None else f"{learner.controller} (labelled by {expert})"
            counts = write_dataset(tmp / "dataset.h5", specs, shards, cfg, p_hash, driver)
            return {"plan_hash": p_hash, **ex.describe(),
                    "resumed_runs": len(specs) - len(todo),
                    "wall_time_s": time.perf_counter() - t0, "generation_wall_time_s": gen_wall,
                    "samples_per_s": ((done_samples - resumed_samples) / gen_wall) if todo else None,
                    **counts}

        return stage.folder, stage.publish(build, cfg=cfg, upstream=upstream)


def generate(cfg: ExoConfig, *, root: Path | None = None,
             executor: Executor | int | None = None, force: bool = False,
             progress: Progress = SILENT) -> tuple[Path, dict]:
    """gen-data's dataset: the config's plan rolled out by the expert (or the cached one).

    Raises :class:`ExoError` before any work for a zero-run plan, a bad executor, an
    unwritable output folder or an unreachable scheduler.
    """
    specs = plan(cfg)
    check_plan(specs)
    return build_dataset(GEN_DATA.open(data_key(cfg), root, progress=progress), cfg, specs,
                         executor=executor, force=force, progress=progress)
