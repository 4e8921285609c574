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
from exo.config import ExoConfig, content_hash, resolved_dict, validate
from exo.errors import ExoError
from exo.parallel import imap_tasks, resolve_workers

SAMPLE_FIELDS = {
    "theta_r": ("theta_r", np.float32), "dtheta_r": ("dtheta_r", np.float32),
    "T_int": ("T_int", np.float32), "T_intd": ("T_intd", np.float32),
    "T_R": ("T_R", np.float32),
}
UNHASHED = {"solver_time"}
CHUNK_ROWS = 1 << 16
DATA_SECTIONS = ("human", "robot", "straps", "nmpc", "disturbance", "simulation",
                 "trajectories", "dataset")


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


def data_key(cfg: ExoConfig) -> str:
    """Artifact key: the config sections the data depends on, plus the code version."""
    d = resolved_dict(cfg)
    return content_hash({"config": {k: d[k] for k in DATA_SECTIONS}, "version": __version__})


def plan(cfg: ExoConfig) -> list[RunSpec]:
    ds = cfg.dataset
    tids = ds.trajectories if ds.trajectories is not None else range(cfg.trajectories.n_train)
    specs = []
    grid = itertools.product(tids, ds.bodies, ds.cycle_times, ds.control_steps)
    for i, (tid, body, tc, h) in enumerate(grid):
        n = round(ds.cycles_per_run * tc / h)
        specs.append(RunSpec(i, int(tid), body.mass, body.height, float(tc), float(h),
                             ds.seed + i, n))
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


def _worker_controller(cfg_json: str):
    """Config and NMPC controller of this process, built once per config."""
    if _WORKER.get("key") != cfg_json:
        from exo.controllers import NmpcController

        cfg = validate(json.loads(cfg_json))
        _WORKER.update(key=cfg_json, cfg=cfg, ctl=NmpcController(cfg))
    return _WORKER["cfg"], _WORKER["ctl"]


def init_worker(cfg_json: str) -> None:
    """Pool initializer: build (or load) the compiled solver before the first task."""
    _worker_controller(cfg_json)


def rollout(spec: RunSpec, cfg_json: str) -> dict:
    """Run one planned rollout and return its samples and outcome (no files written)."""
    from exo.simulator import make_case, simulate

    cfg, ctl = _worker_controller(cfg_json)
    case = make_case(cfg, mass=spec.mass, height=spec.height, cycle_time=spec.cycle_time,
                     trajectory=spec.trajectory, control_step=spec.control_step,
                     disturbance=cfg.dataset.disturbance, n_cycles=cfg.dataset.cycles_per_run)
    a = cfg.dataset.initial_offset_deg
    if a > 0:
        offset = np.random.default_rng(spec.seed).uniform(-a, a, 3)
        case = dataclasses.replace(case, robot_offset=np.radians(offset))
    run = simulate(case, ctl, ctl.kernels)
    s = run.series
    n = run.n_steps
    T_R = s["T_R"]
    T_R_prev = np.vstack([np.zeros((1, 3)), T_R[:-1]]) if n else np.zeros((0, 3))
    out = {key: s[src].astype(dt) for key, (src, dt) in SAMPLE_FIELDS.items()}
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


def _local_results(todo: list[RunSpec], cfg_json: str, workers: int) -> Iterator[tuple[RunSpec, dict]]:
    yield from imap_tasks(functools.partial(rollout, cfg_json=cfg_json), todo, workers,
                          init_worker, (cfg_json,))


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


def _dask_results(todo, cfg_json, client) -> Iterator[tuple[RunSpec, dict]]:
    from dask.distributed import as_completed

    futures = client.map(rollout, todo, cfg_json=cfg_json, pure=False)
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
                   p_hash: str) -> dict:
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
    key = data_key(cfg)
    final = stage_dir("gen-data", key, root)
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
            results = _dask_results(todo, cfg_json, client)
        else:
            results = _local_results(todo, cfg_json, min(workers, max(len(todo), 1)))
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
        counts = write_dataset(tmp / "dataset.h5", specs, shards, cfg, p_hash)
        return {"plan_hash": p_hash, "executor": executor, "workers": workers,
                "resumed_runs": len(specs) - len(todo),
                "wall_time_s": time.perf_counter() - t0, "generation_wall_time_s": gen_wall,
                "samples_per_s": ((done_samples - resumed_samples) / gen_wall) if todo else None,
                **counts}

    manifest = publish(final, "gen-data", key, build, replaced=found.damage,
                       config=resolved_dict(cfg))
    shutil.rmtree(work, ignore_errors=True)
    return final, manifest
