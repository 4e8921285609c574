"""``exo gen-data``: the NMPC closed-loop dataset (SPEC §7), planned, parallel, resumable.

The plan is the grid ``dataset.trajectories × bodies × cycle_times × control_steps`` in
that nesting order; run ``i`` has seed ``dataset.seed + i``.  Rollouts fan out to worker
processes (``local``: multiprocessing, one per core by default; ``dask``: a Dask
distributed cluster), each of which builds the compiled NMPC once and keeps it.  Only the
main process writes files.

Layout::

    <artifacts>/gen-data/<key>/            finished artifact (renamed into place whole)
        dataset.h5
        manifest.json                       resolved config, code version, plan hash,
                                            counts, content hash, wall time
    <artifacts>/gen-data/<key>.partial/     work in progress (kept on interrupt)
        runs/<run_id>.npz                   one finished rollout each, written atomically

``dataset.h5`` (chunked, gzip, plain h5py)::

    /samples/theta_r, dtheta_r, T_int, T_intd   (N, 3) float32  network inputs
    /samples/T_R                                (N, 3) float32  NMPC output (the target)
    /samples/T_R_prev                           (N, 3) float32  previously applied T_R
    /samples/t, control_step                    (N,)   float32  s
    /samples/run_id                             (N,)   int32
    /samples/solver_status                      (N,)   int8     0 solved, 1 iteration cap,
                                                                2 QP fail, 3 non-finite,
                                                                4 line search
    /samples/solver_iterations                  (N,)   int16
    /samples/solver_time                        (N,)   float32  s (wall time; not hashed)
    /runs/<column>                              one row per run: run_id, trajectory, mass,
                                                height, cycle_time, control_step, seed,
                                                start, n_samples, solver_failures,
                                                outcome ("ok"/"diverged"), reason
    attrs: config (JSON), plan_hash, content_hash, version

The content hash covers every dataset except ``solver_time`` (wall-clock timing differs
between runs of the same plan), so an interrupted-and-resumed run, an uninterrupted one and
a Dask one hash the same.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

import h5py
import numpy as np

from exo import __version__
from exo.artifacts import check_cached, ensure_writable, publish, stage_dir
from exo.config import SOLVER_MODE, ExoConfig, Sampling, content_hash, resolved_dict, stage_config, validate
from exo.errors import ExoError
from exo.parallel import imap_tasks, resolve_workers

SAMPLE_FIELDS = {
    "theta_r": ("theta_r", np.float32), "dtheta_r": ("dtheta_r", np.float32),
    "T_int": ("T_int", np.float32), "T_intd": ("T_intd", np.float32),
    "T_R": ("T_R", np.float32),
}
UNHASHED = {"solver_time"}
CHUNK_ROWS = 1 << 16
DATA_READS = ("human", "robot", "straps", "nmpc", "disturbance", "simulation", "trajectories",
              "dataset")
"""What the rollouts read (less :data:`~exo.config.SOLVER_MODE`)."""


@dataclass(frozen=True)
class RunSpec:
    """One planned rollout."""

    run_id: int
    trajectory: int
    mass: float
    height: float
    cycle_time: float
    control_step: float
    seed: int
    n_samples: int
    disturbance_scale: float = 0.0
    """Factor on the config's disturbance amplitudes (0: no disturbance)."""
    disturbance_phase: float = 0.0
    """Added to every disturbance term's phase, rad."""


def data_key(cfg: ExoConfig) -> str:
    """Artifact key: the config sections the data depends on, plus the code version."""
    return content_hash({"config": stage_config(cfg, DATA_READS, SOLVER_MODE),
                         "version": __version__})


def plan(cfg: ExoConfig) -> list[RunSpec]:
    """The rollouts: the grid, or ``dataset.sampling``'s draws over the population."""
    ds = cfg.dataset
    if ds.sampling is not None:
        return sample_plan(cfg, ds.sampling)
    tids = ds.trajectories if ds.trajectories is not None else range(cfg.trajectories.n_train)
    specs = []
    grid = itertools.product(tids, ds.bodies, ds.cycle_times, ds.control_steps)
    scale = 1.0 if ds.disturbance else 0.0
    for i, (tid, body, tc, h) in enumerate(grid):
        n = round(ds.cycles_per_run * tc / h)
        specs.append(RunSpec(i, int(tid), body.mass, body.height, float(tc), float(h),
                             ds.seed + i, n, scale))
    return specs


def sample_plan(cfg: ExoConfig, sa: Sampling, seed: int | None = None) -> list[RunSpec]:
    """``sa.runs`` rollouts drawn as ``sa`` says: height, BMI, cycle time,
    disturbance amplitude and phase from one scrambled Latin hypercube (seeded), the
    disturbance's on/off, the trajectory and the control step from a generator of the
    same seed.  Heights, masses and times are rounded (to 0.1 mm, 0.1 kg, 1 ms) so plans print and hash
    stably."""
    from scipy.stats import qmc

    ds = cfg.dataset
    seed = sa.seed if seed is None else seed
    runs = sa.runs
    tids = ds.trajectories if ds.trajectories is not None else range(cfg.trajectories.n_train)
    tids = [int(t) for t in tids]
    u = qmc.LatinHypercube(d=5, seed=np.random.default_rng(seed)).random(runs)
    rng = np.random.default_rng([seed, 1])

    def span(r, x):
        return r[0] + (r[1] - r[0]) * x

    specs = []
    for i in range(runs):
        h = round(float(span(sa.heights, u[i, 0])), 4)
        mass = round(float(span(sa.bmi, u[i, 1])) * h * h, 1)
        if sa.cycle_time_scale == "log":
            lo, hi = np.log(sa.cycle_times[0]), np.log(sa.cycle_times[1])
            tc = round(float(np.exp(lo + (hi - lo) * u[i, 2])), 3)
        else:
            tc = round(float(span(sa.cycle_times, u[i, 2])), 3)
        on = rng.random() < sa.disturbance_share
        scale = round(float(span(sa.disturbance_scales, u[i, 3])), 3) if on else 0.0
        phase = round(float(2 * np.pi * u[i, 4]), 4) if on else 0.0
        tid = tids[int(rng.integers(len(tids)))]
        step = float(ds.control_steps[int(rng.integers(len(ds.control_steps)))])
        n = round(ds.cycles_per_run * tc / step)
        specs.append(RunSpec(i, tid, mass, h, tc, step, ds.seed + seed * 100_003 + i, n,
                             scale, phase))
    return specs


def check_plan(specs: list[RunSpec]) -> None:
    if not specs:
        raise ExoError("dataset: the plan has zero runs (dataset.trajectories, bodies, "
                       "cycle_times and control_steps must all be non-empty)")


def preflight(cfg: ExoConfig, specs: list[RunSpec]) -> list[str]:
    """Warnings of the pre-run NMPC loop check for every body and control step planned."""
    from exo.stability import loop_warnings

    return loop_warnings(cfg, [(s.mass, s.height, s.control_step) for s in specs])


def plan_hash(specs: list[RunSpec]) -> str:
    return content_hash([asdict(s) for s in specs])


# -- the worker side --------------------------------------------------------------------

_WORKER: dict = {}


@dataclass(frozen=True)
class Learner:
    """A learned controller that drives the rollouts while the expert only labels (DAgger)."""

    controller: str  # "nmpc-dnn" or "hybrid"
    policy: object  # exo.policy.NumpyPolicy
    input_set: str
    key: str  # the model's hash: identifies the learner across processes


def _worker_controller(cfg_json: str, learner: Learner | None = None):
    """Config and controller of this process, built once per config: the NMPC, or the
    learner with the NMPC labelling every state it visits."""
    if _WORKER.get("key") != (cfg_json, learner.key if learner else None):
        from exo.config import Guard
        from exo.controllers import ExpertLabels, NmpcController, make_controller

        cfg = validate(json.loads(cfg_json))
        ctl = NmpcController(cfg)
        if learner is not None:  # unguarded: DAgger wants the states the learner reaches
            bare = cfg.model_copy(update={"guard": Guard()})
            ctl = ExpertLabels(make_controller(learner.controller, bare, ctl.kernels,
                                               learner.policy, learner.input_set), ctl)
        _WORKER.update(key=(cfg_json, learner.key if learner else None), cfg=cfg, ctl=ctl)
    return _WORKER["cfg"], _WORKER["ctl"]


def init_worker(cfg_json: str, learner: Learner | None = None) -> None:
    """Pool initializer: build (or load) the compiled solver before the first task."""
    _worker_controller(cfg_json, learner)


def run_case(cfg: ExoConfig, spec: RunSpec):
    """The simulator case of one planned rollout (its disturbance and initial offset)."""
    from exo.simulator import make_case

    case = make_case(cfg, mass=spec.mass, height=spec.height, cycle_time=spec.cycle_time,
                     trajectory=spec.trajectory, control_step=spec.control_step,
                     disturbance=spec.disturbance_scale > 0, n_cycles=cfg.dataset.cycles_per_run,
                     disturbance_scale=spec.disturbance_scale,
                     disturbance_phase=spec.disturbance_phase)
    a = cfg.dataset.initial_offset_deg
    if a > 0:
        offset = np.random.default_rng(spec.seed).uniform(-a, a, 3)
        case = dataclasses.replace(case, robot_offset=np.radians(offset))
    return case


def rollout(spec: RunSpec, cfg_json: str, learner: Learner | None = None) -> dict:
    """Run one planned rollout and return its samples and outcome (no files written).
    With a learner, the learner drives and the targets are the expert's labels."""
    from exo.simulator import simulate

    cfg, ctl = _worker_controller(cfg_json, learner)
    run = simulate(run_case(cfg, spec), ctl, ctl.kernels)
    s = run.series
    n = run.n_steps
    T_R = s["T_R"]  # what was applied
    T_R_prev = np.vstack([np.zeros((1, 3)), T_R[:-1]]) if n else np.zeros((0, 3))
    out = {key: s[src].astype(dt) for key, (src, dt) in SAMPLE_FIELDS.items()}
    if learner is not None:
        out["T_R"] = ctl.labels[:n].astype(np.float32)
    out.update(
        T_R_prev=T_R_prev.astype(np.float32),
        t=s["t"].astype(np.float32),
        control_step=np.full(n, spec.control_step, np.float32),
        run_id=np.full(n, spec.run_id, np.int32),
        solver_status=s["solver_status"].astype(np.int8),
        solver_iterations=s["solver_iterations"].astype(np.int16),
        solver_time=s["solver_time"].astype(np.float32),
    )
    out["_outcome"] = np.array(run.outcome)
    out["_reason"] = np.array(run.reason)
    return out


# -- executors --------------------------------------------------------------------------


def _local_results(todo: list[RunSpec], cfg_json: str, workers: int,
                   learner: Learner | None = None) -> Iterator[tuple[RunSpec, dict]]:
    yield from imap_tasks(functools.partial(rollout, cfg_json=cfg_json, learner=learner), todo,
                          workers, init_worker, (cfg_json, learner))


def connect_dask(scheduler: str | None, workers: int):
    """A Dask client: the given scheduler, or a local cluster of ``workers`` processes."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise ExoError("--executor dask needs dask.distributed: pip install 'exo[cluster]'") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError) as exc:
            raise ExoError(f"--scheduler {scheduler}: cannot reach the Dask scheduler "
                           f"({type(exc).__name__})") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    return Client(cluster), cluster


def _dask_results(todo, cfg_json, client, learner=None) -> Iterator[tuple[RunSpec, dict]]:
    from dask.distributed import as_completed

    futures = client.map(rollout, todo, cfg_json=cfg_json, learner=learner, pure=False)
    by_key = {f.key: spec for f, spec in zip(futures, todo, strict=True)}
    try:
        for fut in as_completed(futures):
            yield by_key[fut.key], fut.result()
    except BaseException:
        client.cancel(futures)
        raise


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


def _hash_groups(groups: dict[str, dict[str, np.ndarray]]) -> str:
    h = hashlib.sha256()
    for group in ("samples", "runs"):
        for name in sorted(groups[group]):
            if name in UNHASHED:
                continue
            arr = np.asarray(groups[group][name])
            if arr.dtype.kind in "OUS":
                arr = np.array([str(x.decode() if isinstance(x, bytes) else x) for x in arr])
                blob = "\x00".join(arr.tolist()).encode()
                h.update(f"{group}/{name}:str:{arr.shape}".encode() + blob)
                continue
            h.update(f"{group}/{name}:{arr.dtype.str}:{arr.shape}".encode())
            h.update(np.ascontiguousarray(arr).tobytes())
    return h.hexdigest()[:16]


def dataset_content_hash(path: Path) -> str:
    """SHA-256 over every dataset but the timing ones, in sorted order."""
    with h5py.File(path, "r") as f:
        return _hash_groups({g: {k: v[()] for k, v in f[g].items()} for g in ("samples", "runs")})


def write_dataset(path: Path, specs: list[RunSpec], shards: dict[int, dict], cfg: ExoConfig,
                  p_hash: str, driver: str = "nmpc") -> dict:
    fields = [*SAMPLE_FIELDS, "T_R_prev", "t", "control_step", "run_id", "solver_status",
              "solver_iterations", "solver_time"]
    ordered = [shards[s.run_id] for s in specs]
    samples = {name: np.concatenate([d[name] for d in ordered]) for name in fields}
    n = np.array([len(d["t"]) for d in ordered], np.int64)
    runs = {
        "run_id": np.array([s.run_id for s in specs], np.int32),
        "trajectory": np.array([s.trajectory for s in specs], np.int32),
        "mass": np.array([s.mass for s in specs]),
        "height": np.array([s.height for s in specs]),
        "cycle_time": np.array([s.cycle_time for s in specs]),
        "control_step": np.array([s.control_step for s in specs]),
        "seed": np.array([s.seed for s in specs], np.int64),
        "disturbance_scale": np.array([s.disturbance_scale for s in specs]),
        "disturbance_phase": np.array([s.disturbance_phase for s in specs]),
        "start": np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64),
        "n_samples": n,
        "solver_failures": np.array([int(np.sum(d["solver_status"] != 0)) for d in ordered]),
        "outcome": np.array([str(d["_outcome"]) for d in ordered], dtype=object),
        "reason": np.array([str(d["_reason"]) for d in ordered], dtype=object),
    }
    c_hash = _hash_groups({"samples": samples, "runs": runs})
    total = int(n.sum())
    with h5py.File(path, "w") as f:
        g = f.create_group("samples")
        for name, arr in samples.items():
            g.create_dataset(name, data=arr, chunks=(min(CHUNK_ROWS, max(total, 1)), *arr.shape[1:]),
                             compression="gzip", compression_opts=1, shuffle=True)
        r = f.create_group("runs")
        for k, v in runs.items():
            r.create_dataset(k, data=v.astype(h5py.string_dtype()) if v.dtype == object else v)
        f.attrs["config"] = json.dumps(resolved_dict(cfg))
        f.attrs["plan_hash"] = p_hash
        f.attrs["content_hash"] = c_hash
        f.attrs["version"] = __version__
        f.attrs["driver"] = driver
    diverged = [(int(s.run_id), str(runs["reason"][i])) for i, s in enumerate(specs)
                if runs["outcome"][i] != "ok"]
    return {"samples": total, "runs": len(specs), "content_hash": c_hash,
            "solver_failures": int(runs["solver_failures"].sum()),
            "diverged_runs": len(diverged), "diverged": diverged[:50]}


ProgressFn = Callable[[int, int, int], None]  # (runs done, runs total, samples done)


def run(cfg: ExoConfig, *, workers: int | None = None, executor: str = "local",
        scheduler: str | None = None, force: bool = False, root: Path | None = None,
        progress: ProgressFn | None = None, on_start: Callable[[list[RunSpec], int], None] | None = None,
        ) -> tuple[Path, dict]:
    """Generate (or reuse) the dataset; return its folder and manifest.

    Raises :class:`ExoError` before any work for a zero-run plan, an unwritable output
    folder or an unreachable scheduler.
    """
    specs = plan(cfg)
    check_plan(specs)
    return build_dataset(cfg, specs, "gen-data", data_key(cfg),
                         config=stage_config(cfg, DATA_READS, SOLVER_MODE), workers=workers,
                         executor=executor, scheduler=scheduler, force=force, root=root,
                         progress=progress, on_start=on_start)


def build_dataset(cfg: ExoConfig, specs: list[RunSpec], stage: str, key: str, *, config: dict,
                  upstream: dict | None = None, learner: Learner | None = None,
                  workers: int | None = None, executor: str = "local",
                  scheduler: str | None = None, force: bool = False, root: Path | None = None,
                  progress: ProgressFn | None = None,
                  on_start: Callable[[list[RunSpec], int], None] | None = None,
                  ) -> tuple[Path, dict]:
    """Roll ``specs`` out (the expert, or ``learner`` labelled by it), in parallel and
    resumable, into ``<stage>/<key>/dataset.h5``; the shared body of gen-data and of
    every DAgger round."""
    final = stage_dir(stage, key, root)
    found = check_cached(final)
    if found.manifest is not None and not force:
        return final, found.manifest
    workers = resolve_workers(workers)
    if executor not in ("local", "dask"):
        raise ExoError(f"--executor: must be local or dask (got {executor!r})")
    ensure_writable(final.parent)
    # every check that can fail comes before anything on disk is touched
    client = cluster = None
    if executor == "dask":
        client, cluster = connect_dask(scheduler, workers)
    # Finished rollouts of this very key are valid whatever the flags: --force recomputes
    # the published dataset, it does not throw away work a Ctrl-C left behind.
    work = final.with_name(final.name + ".partial")
    (work / "runs").mkdir(parents=True, exist_ok=True)
    cfg_json = json.dumps(resolved_dict(cfg))
    p_hash = plan_hash(specs)
    (work / "plan.json").write_text(json.dumps({"plan_hash": p_hash, "runs": len(specs)}))

    shards: dict[int, dict] = {}
    todo = []
    for s in specs:
        d = _load_shard(work, s.run_id)
        if d is None:
            todo.append(s)
        else:
            shards[s.run_id] = d
    if on_start:
        on_start(specs, len(shards))
    t0 = time.perf_counter()
    done_samples = resumed_samples = sum(len(d["t"]) for d in shards.values())
    try:
        results: Iterable[tuple[RunSpec, dict]]
        if client is not None:
            results = _dask_results(todo, cfg_json, client, learner)
        else:
            results = _local_results(todo, cfg_json, min(workers, max(len(todo), 1)), learner)
        for spec, data in results:
            _save_shard(work, spec.run_id, data)
            shards[spec.run_id] = data
            done_samples += len(data["t"])
            if progress:
                progress(len(shards), len(specs), done_samples)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    gen_wall = time.perf_counter() - t0

    def build(tmp: Path) -> dict:
        driver = "nmpc" if learner is None else f"{learner.controller} (labelled by nmpc)"
        counts = write_dataset(tmp / "dataset.h5", specs, shards, cfg, p_hash, driver)
        return {"plan_hash": p_hash, "executor": executor, "workers": workers,
                "resumed_runs": len(specs) - len(todo),
                "wall_time_s": time.perf_counter() - t0, "generation_wall_time_s": gen_wall,
                "samples_per_s": ((done_samples - resumed_samples) / gen_wall) if todo else None,
                **counts}

    manifest = publish(final, stage, key, build, replaced=found.damage, config=config,
                       upstream=upstream)
    shutil.rmtree(work, ignore_errors=True)
    return final, manifest
