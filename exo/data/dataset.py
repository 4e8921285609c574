"""The dataset format: one HDF5 file of closed-loop samples, written and read here only.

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
                                                disturbance_scale, disturbance_phase,
                                                start, n_samples, solver_failures,
                                                outcome ("ok"/"diverged"), reason
    attrs: config (JSON), plan_hash, content_hash, version, driver ("nmpc", or the
           learner that drove a DAgger round's rollouts, labelled by the NMPC)

The content hash covers every dataset except ``solver_time`` (wall-clock timing differs
between runs of the same plan), so an interrupted-and-resumed run, an uninterrupted one and
a Dask one hash the same.
"""

from __future__ import annotations

import hashlib
import json
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np

from exo import __version__
from exo.config.cache_keys import resolved_dict
from exo.config.names import INPUT_SETS
from exo.config.references import reference_label
from exo.config.schema import ExoConfig
from exo.core.errors import ExoError, Hint
from exo.data.plan import RunSpec
from exo.net.network import OUTPUT_FIELDS, input_width
from exo.sim.metrics import reversal_share

SAMPLE_COLUMNS = {
    "theta_r": (np.float32, 3), "dtheta_r": (np.float32, 3), "T_int": (np.float32, 3),
    "T_intd": (np.float32, 3), "T_R": (np.float32, 3), "T_R_prev": (np.float32, 3),
    "t": (np.float32, 1), "control_step": (np.float32, 1), "run_id": (np.int32, 1),
    "solver_status": (np.int8, 1), "solver_iterations": (np.int16, 1),
    "solver_time": (np.float32, 1),
}
"""Every ``/samples`` column: its type and width per sample, in the file's order."""
SAMPLE_BYTES = sum(np.dtype(dt).itemsize * width for dt, width in SAMPLE_COLUMNS.values())
"""Bytes of one sample, uncompressed (the unit of the disk space estimates)."""
UNHASHED = {"solver_time"}
CHUNK_ROWS = 1 << 16


def _hash_groups(groups: dict[str, dict[str, np.ndarray]]) -> str:
    h = hashlib.sha256()
    for group in ("samples", "runs"):
        _hash_group(h, group, groups[group])
    return h.hexdigest()[:16]


def _hash_group(h, group: str, columns: dict[str, np.ndarray]) -> None:
    """Feed ``h`` one group's columns, sorted by name, the timing ones left out."""
    for name in sorted(columns):
        if name in UNHASHED:
            continue
        arr = np.asarray(columns[name])
        if arr.dtype.kind in "OUS":
            arr = np.array([str(x.decode() if isinstance(x, bytes) else x) for x in arr])
            blob = "\x00".join(arr.tolist()).encode()
            h.update(f"{group}/{name}:str:{arr.shape}".encode() + blob)
            continue
        h.update(f"{group}/{name}:{arr.dtype.str}:{arr.shape}".encode())
        h.update(np.ascontiguousarray(arr).tobytes())


def dataset_content_hash(path: Path) -> str:
    """SHA-256 over every dataset but the timing ones, in sorted order."""
    with h5py.File(path, "r") as f:
        return _hash_groups({g: {k: v[()] for k, v in f[g].items()} for g in ("samples", "runs")})


def rollout_samples(series: dict, n: int, spec: RunSpec, outcome: str, reason: str,
                    labels: np.ndarray | None = None) -> dict:
    """One rollout's samples as the dataset stores them (a shard): the simulator's
    ``series`` of ``n`` steps (in a world, the sensed θ_R, θ̇_R, T_int and the expert's own
    T_intd: what a controller reads), ``T_R`` the applied torque (or the expert's ``labels`` when a
    learner drove), ``T_R_prev`` the previous row's ``T_R`` within the run (zero at its
    start), and the run's outcome."""
    applied = series["T_R"]
    src = {name: series[name] for name in ("theta_r", "dtheta_r", "T_int", "T_intd", "t",
                                           "solver_status", "solver_iterations", "solver_time")}
    if "theta_r_s" in series:  # in a world the network learns from what the sensors give
        src.update(theta_r=series["theta_r_s"], dtheta_r=series["dtheta_r_s"],
                   T_int=series["T_int_s"])
    src["T_R"] = applied if labels is None else labels[:n]
    src["T_R_prev"] = np.vstack([np.zeros((1, 3)), applied[:-1]]) if n else np.zeros((0, 3))
    src["control_step"] = np.full(n, spec.control_step)
    src["run_id"] = np.full(n, spec.run_id)
    out = {name: np.asarray(src[name]).astype(dt) for name, (dt, _) in SAMPLE_COLUMNS.items()}
    out["_outcome"] = np.array(outcome)
    out["_reason"] = np.array(reason)
    return out


class ShardFile:
    """One rollout's saved shard (``np.savez``), read a column at a time: ``shard[name]``
    loads that array alone, so a dataset is written from its shards with one column of
    one run in memory (:func:`write_dataset`)."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def __getitem__(self, name: str) -> np.ndarray:
        with np.load(self.path) as z:
            return z[name]


def write_dataset(path: Path, specs: list[RunSpec], shards, cfg: ExoConfig,
                  p_hash: str, driver: str = "nmpc") -> dict:
    """``dataset.h5`` from every planned run's shard (in plan order), with its content
    hash; returns the counts the manifest records.

    ``shards[run_id]`` is the run's columns by name: a dict, or a :class:`ShardFile` on
    disk.  The samples are written and hashed a column of a run at a time (the hash the
    same as over the whole columns, :func:`_hash_groups`), so memory holds the per-run
    table and one column of one run, however many runs there are."""
    fields = list(SAMPLE_COLUMNS)
    ordered = [shards[s.run_id] for s in specs]
    n = np.array([len(d["t"]) for d in ordered], np.int64)
    start = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(np.int64)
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
        "start": start,
        "n_samples": n,
        "solver_failures": np.array([int(np.sum(d["solver_status"] != 0)) for d in ordered]),
        "outcome": np.array([str(d["_outcome"]) for d in ordered], dtype=object),
        "reason": np.array([str(d["_reason"]) for d in ordered], dtype=object),
    }
    if any(s.recorded for s in specs):  # only then: a dataset without hashes as before
        runs["recorded"] = np.array([reference_label(s.recorded) if s.recorded else ""
                                     for s in specs], dtype=object)
    total = int(n.sum())
    h = hashlib.sha256()
    with h5py.File(path, "w") as f:
        g = f.create_group("samples")
        for name in fields:  # the file's column order
            dtype, width = SAMPLE_COLUMNS[name]
            shape = (total,) if width == 1 else (total, width)
            g.create_dataset(name, shape=shape, dtype=dtype,
                             chunks=(min(CHUNK_ROWS, max(total, 1)), *shape[1:]),
                             compression="gzip", compression_opts=1, shuffle=True)
        for name in sorted(fields):  # the hash's order (_hash_groups)
            dtype, width = SAMPLE_COLUMNS[name]
            shape = (total,) if width == 1 else (total, width)
            hashed = name not in UNHASHED
            if hashed:
                h.update(f"samples/{name}:{np.dtype(dtype).str}:{shape}".encode())
            # written in whole chunks (a run's slice straddles chunks: writing it alone would
            # re-compress each gzip chunk once per run that touches it)
            pending: list[np.ndarray] = []
            held = at = 0
            for i, d in enumerate(ordered):
                if n[i] == 0:
                    continue
                col = np.ascontiguousarray(d[name], dtype)
                if len(col) != n[i]:  # a shard whose columns disagree would shift every later row
                    raise ExoError(f"run {specs[i].run_id}: column {name} has {len(col)} rows, "
                                   f"its t {n[i]}; delete its shard to recompute it")
                if hashed:
                    h.update(col.tobytes())
                pending.append(col)
                held += len(col)
                if held >= CHUNK_ROWS:
                    block = np.concatenate(pending)
                    whole = held - held % CHUNK_ROWS
                    g[name][at:at + whole] = block[:whole]
                    at += whole
                    pending, held = [block[whole:]], held - whole
            if held:
                g[name][at:at + held] = np.concatenate(pending)
        r = f.create_group("runs")
        for k, v in runs.items():
            r.create_dataset(k, data=v.astype(h5py.string_dtype()) if v.dtype == object else v)
        _hash_group(h, "runs", runs)
        c_hash = h.hexdigest()[:16]
        f.attrs["config"] = json.dumps(resolved_dict(cfg))
        f.attrs["plan_hash"] = p_hash
        f.attrs["content_hash"] = c_hash
        f.attrs["version"] = __version__
        f.attrs["driver"] = driver
    diverged = [(int(s.run_id), str(runs["reason"][i])) for i, s in enumerate(specs)
                if runs["outcome"][i] != "ok"]
    return {"samples": total, "runs": len(specs), "content_hash": c_hash,
            "solver_failures": int(runs["solver_failures"].sum()),
            "diverged_runs": len(diverged), "diverged": diverged[:50],
            "smoothness_by_step": smoothness_by_step(specs, ordered)}


def smoothness_by_step(specs: list[RunSpec], shards: list[dict]) -> dict[str, dict]:
    """:func:`quality_by_step` of the runs just rolled out (gen-data's summary)."""
    return quality_by_step([s.control_step for s in specs],
                           ((d["T_int"], d["T_intd"], d["T_R_prev"]) for d in shards))


def expert_by_step(path: Path) -> dict[str, dict]:
    """:func:`quality_by_step` of a dataset file's runs (the report's table of the expert
    per control step)."""
    with _readable(path), h5py.File(path, "r") as f:
        if f.attrs.get("driver", "nmpc") != "nmpc":  # a DAgger round's: the learner drove
            return {}
        steps, start, n = (f["runs"][k][()] for k in ("control_step", "start", "n_samples"))
        cols = [f["samples"][k][()] for k in ("T_int", "T_intd", "T_R_prev")]
    return quality_by_step(steps.tolist(), ((c[a:a + k] for c in cols)
                                             for a, k in zip(start, n, strict=True)))


def quality_by_step(steps: list[float], runs) -> dict[str, dict]:
    """Per control step (ms, as text), how the expert did over its runs (``runs`` yields
    each run's ``(T_int, T_intd, T_R_prev)``): the runs with more than 1 % reversing moves
    at some joint, per joint the worst and mean share of reversing moves
    (:func:`exo.sim.metrics.reversal_share`; the applied torque is ``T_R_prev`` one row on,
    whoever drove), and the median and 95th percentile of RMS(T_int − T_intd) / RMS T_intd
    (%)."""
    per: dict[float, list[tuple[np.ndarray, np.ndarray]]] = {}
    for h, (tint, tintd, prev) in zip(steps, runs, strict=True):
        tint, tintd = np.asarray(tint, float), np.asarray(tintd, float)
        denom = np.sqrt(np.mean(tintd ** 2, axis=0)) if len(tint) else np.ones(3)
        err = np.sqrt(np.mean((tint - tintd) ** 2, axis=0)) if len(tint) else np.zeros(3)
        rel = 100.0 * np.divide(err, denom, out=np.zeros(3), where=denom > 0)
        per.setdefault(h, []).append((reversal_share(np.asarray(prev[1:], float)), rel))
    out = {}
    for h, rows in sorted(per.items()):
        rev = np.array([r for r, _ in rows])
        rel = np.array([e for _, e in rows])
        out[f"{h * 1e3:g}"] = {"runs": len(rows),
                               "runs_over_1pct": int(np.sum(np.any(rev > 1.0, axis=1))),
                               "worst_reversing_moves_pct": rev.max(axis=0).tolist(),
                               "mean_reversing_moves_pct": rev.mean(axis=0).tolist(),
                               "median_relative_error_pct": np.median(rel, axis=0).tolist(),
                               "p95_relative_error_pct": np.percentile(rel, 95, axis=0).tolist()}
    return out


def dataset_hash(path: Path) -> str:
    """The content hash a dataset file records (its identity in every downstream key)."""
    with h5py.File(path, "r") as f:
        if "content_hash" not in f.attrs:
            raise ExoError(f"{path}: no content_hash attribute (not a gen-data dataset)")
        return str(f.attrs["content_hash"])


def check_dataset(path: Path, fields: tuple[str, ...]) -> None:
    """One-line errors for a missing file, a non-HDF5 file or a missing field."""
    if not path.is_file():
        raise ExoError(f"{path}: dataset not found", hint=Hint("gen-data", instead="dataset"))
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise ExoError(f"{path}: not an HDF5 file") from None
    with f:
        for name in (*[f for f in fields if f != "body"], *OUTPUT_FIELDS, "run_id",
                     "solver_status"):
            if f"samples/{name}" not in f:
                raise ExoError(f"{path}: dataset has no field samples/{name}")
        for name in ("run_id", "outcome", "mass", "height"):
            if f"runs/{name}" not in f:
                raise ExoError(f"{path}: dataset has no field runs/{name}")


def load_arrays(path: Path, cfg: ExoConfig):
    """``(X, Y, run_id, runs)`` float32 / int32 after the explicit filters, read once into
    preallocated arrays (no intermediate copies of the columns)."""
    with _readable(path):
        runs = read_runs(path)
        ((X, Y, run_id),) = _chunks(path, cfg, runs, None)
        return X, Y, run_id, runs


def iter_arrays(path: Path, cfg: ExoConfig, runs: dict, rows: int):
    """:func:`load_arrays`' ``(X, Y, run_id)`` a block of ``rows`` samples at a time, in
    file order (the same values, in bounded memory)."""
    with _readable(path):
        yield from _chunks(path, cfg, runs, rows)


def read_runs(path: Path) -> dict:
    """The runs table's ``run_id``, ``mass`` and ``height`` columns."""
    with _readable(path), h5py.File(path, "r") as f:
        return {k: f["runs"][k][()] for k in ("run_id", "mass", "height")}


@contextmanager
def _readable(path: Path):
    try:
        yield
    except (OSError, KeyError, ValueError) as exc:
        raise ExoError(f"{path}: cannot read the dataset ({type(exc).__name__}: "
                       f"{str(exc).splitlines()[0][:80]}); the file is damaged (gen-data "
                       f"verifies and rebuilds its artifact)", hint=Hint("gen-data")) from None


def _chunks(path: Path, cfg: ExoConfig, runs: dict, rows: int | None):
    """The filtered inputs and targets of ``path`` in blocks of ``rows`` samples (None: one
    block of all of them)."""
    d = cfg.dnn
    fields = INPUT_SETS[d.inputs]
    with h5py.File(path, "r") as f:
        s = f["samples"]
        n = s["run_id"].shape[0]
        # a learner's rollout (DAgger) that diverged still visited states the expert
        # labelled; only an expert that diverged gives bad targets
        expert = f.attrs.get("driver", "nmpc") == "nmpc"
        bad = None
        if d.exclude_diverged and expert:
            outcome = f["runs/outcome"].asstr()[()]
            bad = f["runs/run_id"][()][outcome != "ok"]
        step = max(n, 1) if rows is None else rows
        for a in range(0, max(n, 1), step):
            b = min(a + step, n)
            run_id = s["run_id"][a:b]
            keep = np.ones(b - a, bool)
            if d.exclude_failed_solves:
                keep &= s["solver_status"][a:b] == 0
            if bad is not None:
                keep &= ~np.isin(run_id, bad)
            X = np.empty((b - a, input_width(d.inputs)), np.float32)
            col = 0
            for name in fields:
                if name == "body":  # the run's subject, per sample
                    row = np.searchsorted(runs["run_id"], run_id)
                    X[:, col], X[:, col + 1] = runs["mass"][row], runs["height"][row]
                    col += 2
                elif name == "control_step":
                    if b > a:
                        s["control_step"].read_direct(X, np.s_[a:b], np.s_[:, col])
                    col += 1
                else:
                    if b > a:
                        s[name].read_direct(X, np.s_[a:b, :], np.s_[:, col:col + 3])
                    col += 3
            Y = np.empty((b - a, 3), np.float32)
            if b > a:
                s["T_R"].read_direct(Y, np.s_[a:b, :])
            if not keep.all():
                X, Y, run_id = X[keep], Y[keep], run_id[keep]
            yield X, Y, run_id
