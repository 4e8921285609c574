"""Fitting the network to the NMPC's outputs (Section 3.3): ``exo train`` and DAgger's rounds.

Layout under ``<artifacts>/train/<key>/`` (``key`` covers the ``dnn`` config, the dataset's
content hash and the package version)::

    model.pt        state_dict (tensors only: torch.load(..., weights_only=True))
    model.json      architecture, input/output names, scalers, dataset hash, training config
    history.json    per epoch: train and validation MSE (%), epoch seconds
    manifest.json   summary: final MSEs, sizes, wall time
while training, ``<key>.partial/checkpoint.pt`` (model, optimiser, history, epoch) is
written every ``dnn.checkpoint_every`` epochs, and an interrupted run resumes from it.

**MSE in %** is ``100 · mean((ŷ_s − y_s)²)`` over samples and the three outputs, with
outputs scaled to [−1, 1] by the training split's min/max (so 0.070 % is an RMS error of
2.6 % of the half-range).  Validation takes whole runs: every run of ``dnn.val_bodies``
and a seeded ``val_fraction`` of the others.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from exo.config.names import INPUT_SETS
from exo.core.errors import ExoError
from exo.core.progress import SILENT, Progress
from exo.data.dataset import check_dataset, dataset_hash, iter_arrays, load_arrays, read_runs
from exo.learn.fused_train import FusedMlp
from exo.net.network import (
    OUTPUT_FIELDS,
    Scaler,
    build_mlp,
    column_names,
    input_width,
    read_meta,
    save_model,
)
from exo.net.policy import dataset_plant, model_hash
from exo.pipeline.keys import train_key
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage import CachedStage
from exo.pipeline.stage_graph import TRAIN


def resolve_device(device: str) -> str:
    """``cpu``, ``cuda`` or ``auto`` (CUDA when available) → the torch device to use."""
    import torch  # optional: the train extra; inference never needs it

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ExoError("device: cuda is not available on this machine (torch "
                       f"{torch.__version__}); use cpu or auto", argument="device")
    if device not in ("cpu", "cuda"):
        raise ExoError(f"device: must be cpu, cuda or auto (got {device!r})", argument="device")
    return device


def validation_runs(runs: dict, cfg: ExoConfig) -> np.ndarray:
    """The run ids held out for validation: every run of ``dnn.val_bodies`` and a seeded
    ``val_fraction`` of the others (whole runs only)."""
    d = cfg.dnn
    held = np.zeros(len(runs["run_id"]), bool)
    for b in d.val_bodies:
        held |= np.isclose(runs["mass"], b.mass) & np.isclose(runs["height"], b.height)
    others = runs["run_id"][~held]
    rng = np.random.default_rng(d.seed)
    n_val = round(d.val_fraction * len(others))
    return np.concatenate([runs["run_id"][held], rng.permutation(others)[:n_val]])


def split_runs(run_id: np.ndarray, runs: dict, cfg: ExoConfig) -> np.ndarray:
    """Boolean mask of validation samples: whole runs only."""
    return np.isin(run_id, validation_runs(runs, cfg))


class TensorRows:
    """Rows held in memory as two tensors (inputs, outputs)."""

    def __init__(self, X, Y):
        self.X, self.Y, self.n = X, Y, X.shape[0]

    def chunks(self, rows: int):
        for i in range(0, self.n, rows):
            yield self.X[i:i + rows], self.Y[i:i + rows]


class RowFiles:
    """Rows in two raw float32 files (``<name>.x``, ``<name>.y``), read a chunk at a time
    into one reused buffer each: memory stays that of a chunk whatever the rows' number."""

    def __init__(self, base: Path, n_in: int, n_out: int, device: str = "cpu"):
        self.px, self.py = base.with_suffix(".x"), base.with_suffix(".y")
        self.n_in, self.n_out, self.device, self.n = n_in, n_out, device, 0

    def create(self) -> RowFiles:
        self.px.write_bytes(b"")
        self.py.write_bytes(b"")
        return self

    def append(self, X: np.ndarray, Y: np.ndarray) -> None:
        with open(self.px, "ab") as fx, open(self.py, "ab") as fy:
            np.ascontiguousarray(X, np.float32).tofile(fx)
            np.ascontiguousarray(Y, np.float32).tofile(fy)
        self.n += len(X)

    def chunks(self, rows: int):
        import torch  # optional: the train extra; inference never needs it

        bx, by = np.empty((rows, self.n_in), np.float32), np.empty((rows, self.n_out), np.float32)
        with open(self.px, "rb") as fx, open(self.py, "rb") as fy:
            for i in range(0, self.n, rows):
                k = min(rows, self.n - i)
                fx.readinto(memoryview(bx[:k]).cast("B"))
                fy.readinto(memoryview(by[:k]).cast("B"))
                yield (torch.from_numpy(bx[:k]).to(self.device),
                       torch.from_numpy(by[:k]).to(self.device))


def mse_full(model, data, chunk: int, backward: bool) -> float:
    """Mean squared error over all rows of ``data`` (:class:`TensorRows` or
    :class:`RowFiles`), chunk by chunk in row order; accumulates gradients if asked."""
    import torch  # optional: the train extra; inference never needs it

    n = data.n
    total = 0.0
    for xb, yb in data.chunks(chunk):
        if backward:
            loss = torch.sum((model(xb) - yb) ** 2) / (n * yb.shape[1])
            loss.backward()
            total += loss.detach().item()
        else:
            with torch.no_grad():
                total += float(torch.sum((model(xb) - yb) ** 2)) / (n * yb.shape[1])
    return total


def _subsample(n: int, rows: int, seed: int) -> np.ndarray | None:
    """The sorted rows the envelope is measured on (None: all of them)."""
    if n <= rows:
        return None
    return np.sort(np.random.default_rng(seed).choice(n, rows, replace=False))


def input_envelope(Xs: np.ndarray, raw: Scaler, rows: int = 1 << 20, seed: int = 0) -> dict:
    """What the runtime guard needs of the training inputs (``Xs`` already scaled): their
    raw min and max (``raw``: after DAgger they exceed the warm start's scalers), their
    mean, a whitening matrix ``W`` with ``d² = |W (x_s − mean)|²`` the squared Mahalanobis
    distance, and d²'s largest value and 99.99th percentile over (up to ``rows``) rows."""
    idx = _subsample(len(Xs), rows, seed)
    return _envelope(Xs if idx is None else Xs[idx], raw)


def _envelope(sub: np.ndarray, raw: Scaler) -> dict:
    sub = sub.astype(np.float64)
    mean = sub.mean(axis=0)
    cov = np.cov(sub, rowvar=False) + 1e-9 * np.eye(sub.shape[1])  # constant columns
    W = np.linalg.inv(np.linalg.cholesky(cov))
    d2 = np.sum(((sub - mean) @ W.T) ** 2, axis=1)
    return {"lo": raw.lo.tolist(), "hi": raw.hi.tolist(),
            "mean": mean.tolist(), "whiten": W.tolist(), "d2_max": float(d2.max()),
            "d2_p9999": float(np.percentile(d2, 99.99)), "rows": len(sub)}


def prepare(datasets: list[Path], cfg: ExoConfig, scalers: tuple | None = None):
    """Training and validation arrays, scaled to [−1, 1] by the training split's min/max
    (or by ``scalers`` = (input, output) of a warm-start model), and the training inputs'
    raw min/max.  Each dataset is split on its own (whole runs), so the gen-data set's
    validation runs stay the same in every DAgger round and never train a model that a
    later round starts from."""
    parts = []
    for path in datasets:
        X, Y, run_id, runs = load_arrays(path, cfg)
        val = split_runs(run_id, runs, cfg)
        parts.append((X[~val], Y[~val], X[val], Y[val]))
        del X, Y
    Xtr, Ytr, Xva, Yva = (np.concatenate([p[i] for p in parts]) if len(parts) > 1 else parts[0][i]
                          for i in range(4))
    del parts
    if len(Xtr) == 0:
        raise ExoError(f"{datasets[0]}: no training samples left after the split and filters")
    raw = Scaler.fit(Xtr)
    sx, sy = scalers if scalers is not None else (raw, Scaler.fit(Ytr))
    for arr, sc in ((Xtr, sx), (Xva, sx), (Ytr, sy), (Yva, sy)):
        arr *= sc.a.astype(np.float32)
        arr += sc.b.astype(np.float32)
    return Xtr, Ytr, Xva, Yva, sx, sy, raw


def prepare_stream(datasets: list[Path], cfg: ExoConfig, scalers: tuple | None,
                   stage: CachedStage, device: str, rows: int = 1 << 18):
    """:func:`prepare`'s split, scalers and envelope without holding the dataset: the
    datasets are read ``rows`` samples at a time, twice (the training split's min/max,
    then the scaled rows into :class:`RowFiles` in the stage's work folder), and the
    envelope's subsample is gathered in a third pass over the scaled inputs.  Every value
    equals the in-memory path's (the same float32 operations in the same order)."""
    n_in = input_width(cfg.dnn.inputs)
    splits, ntr, total = [], 0, 0
    lo_x, hi_x = np.full(n_in, np.inf), np.full(n_in, -np.inf)
    lo_y, hi_y = np.full(3, np.inf), np.full(3, -np.inf)
    for path in datasets:
        runs = read_runs(path)
        val_runs = validation_runs(runs, cfg)
        splits.append((path, runs, val_runs))
        for X, Y, run_id in iter_arrays(path, cfg, runs, rows):
            keep = ~np.isin(run_id, val_runs)
            total += len(X)
            if keep.any():
                Xt, Yt = X[keep], Y[keep]
                lo_x, hi_x = np.minimum(lo_x, Xt.min(axis=0)), np.maximum(hi_x, Xt.max(axis=0))
                lo_y, hi_y = np.minimum(lo_y, Yt.min(axis=0)), np.maximum(hi_y, Yt.max(axis=0))
                ntr += len(Xt)
    if ntr == 0:
        raise ExoError(f"{datasets[0]}: no training samples left after the split and filters")
    stage.work.mkdir(parents=True, exist_ok=True)
    for old in stage.work.glob("*.[xy]"):  # an interrupted pass's rows: rewritten below
        old.unlink()
    stage.require_space(4 * (n_in + 3) * total, "the streamed training rows")
    raw = Scaler.from_bounds(lo_x, hi_x)
    sx, sy = scalers if scalers is not None else (raw, Scaler.from_bounds(lo_y, hi_y))
    ax, bx, ay, by = (v.astype(np.float32) for v in (sx.a, sx.b, sy.a, sy.b))
    tr = RowFiles(stage.work / "train", n_in, 3, device).create()
    va = RowFiles(stage.work / "val", n_in, 3, device).create()
    for path, runs, val_runs in splits:
        for X, Y, run_id in iter_arrays(path, cfg, runs, rows):
            val = np.isin(run_id, val_runs)
            for mask, dst in ((~val, tr), (val, va)):
                x, y = X[mask], Y[mask]
                x *= ax
                x += bx
                y *= ay
                y += by
                dst.append(x, y)
    idx = _subsample(tr.n, 1 << 20, cfg.dnn.seed)
    return tr, va, sx, sy, raw, _envelope(_gather(tr, idx, rows), raw)


def _gather(data: RowFiles, idx: np.ndarray | None, rows: int) -> np.ndarray:
    """The inputs of rows ``idx`` (sorted; None: all) of a :class:`RowFiles`, in one pass."""
    parts = []
    with open(data.px, "rb") as fx:
        for i in range(0, data.n, rows):
            k = min(rows, data.n - i)
            block = np.fromfile(fx, np.float32, k * data.n_in).reshape(k, data.n_in)
            if idx is None:
                parts.append(block)
            else:
                a, b = np.searchsorted(idx, [i, i + k])
                parts.append(block[idx[a:b] - i])
    return np.concatenate(parts)


def _optimizer(model, d):
    import torch  # optional: the train extra; inference never needs it

    if d.optimizer == "rprop":
        return torch.optim.Rprop(model.parameters(), lr=d.rprop_lr, etas=tuple(d.rprop_etas),
                                 step_sizes=tuple(d.rprop_step_sizes))
    return torch.optim.Adam(model.parameters(), lr=d.adam_lr)


def save_checkpoint(path: Path, model, opt, history: list[dict], epoch: int) -> None:
    """``<work>/checkpoint.pt``: weights, optimizer state, history, epoch and RNG state,
    written to a temporary name and renamed (a crash never leaves half a checkpoint)."""
    import torch  # optional: the train extra; inference never needs it

    tmp = path.with_name(path.name + ".tmp")
    # through a file object: a full disk is then an OSError (ENOSPC), which the stage turns
    # into one line (torch.save to a path raises a RuntimeError of its zip writer instead)
    with open(tmp, "wb") as fh:
        torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(),
                    "history": json.dumps(history), "epoch": epoch,
                    "rng": torch.get_rng_state()}, fh)
    os.replace(tmp, path)


def load_training_state(path: Path, model, opt, dev) -> tuple[list[dict], int]:
    """Restore a checkpoint into ``model`` and ``opt``; return (history, epochs done)."""
    import torch  # optional: the train extra; inference never needs it

    if not path.is_file():
        return [], 0
    state = torch.load(path, map_location=dev, weights_only=True)
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["rng"])
    return json.loads(state["history"]), int(state["epoch"])


def full_batch(model, d, dev: str):
    """The full-batch pass ``mse(data, chunk, backward)`` of ``dnn.kernel``: torch's
    autograd (:func:`mse_full`) or the fused C sweep (:class:`exo.learn.fused_train.FusedMlp`)."""
    if d.kernel == "torch":
        return lambda data, chunk, backward: mse_full(model, data, chunk, backward)
    if dev != "cpu":
        raise ExoError(f"dnn.kernel: fused runs on the CPU, not on {dev!r} (use --device cpu "
                       f"or dnn.kernel: torch)")
    return FusedMlp(model, d.threads or os.cpu_count() or 1).mse


def _epoch(model, opt, rows, d, epoch: int, g, mse_pass) -> float:
    """One epoch; returns the training MSE (full batch for Rprop: before its step)."""
    import torch  # optional: the train extra; inference never needs it

    model.train()
    if d.optimizer == "rprop":
        opt.zero_grad()
        mse = mse_pass(rows, d.chunk_rows, True)
        opt.step()
        return mse
    tX, tY = rows.X, rows.Y  # mini-batches need the rows in memory (dnn.data: memory)
    g.manual_seed(d.seed + epoch)
    perm = torch.randperm(len(tX), generator=g)
    acc = 0.0
    for i in range(0, len(tX), d.batch_size):
        idx = perm[i:i + d.batch_size].to(tX.device)
        opt.zero_grad()
        loss = torch.mean((model(tX[idx]) - tY[idx]) ** 2)
        loss.backward()
        opt.step()
        acc += loss.detach().item() * len(idx)
    return acc / len(tX)


def train(cfg: ExoConfig, *, dataset: Path | list[Path], device: str = "cpu",
          force: bool = False, root: Path | None = None, progress: Progress = SILENT,
          stop_after: int | None = None, init: Path | None = None) -> tuple[Path, dict]:
    """Train (or reuse) the network on ``dataset`` (one file, or several stacked); return
    the model folder and manifest.  ``init``: a model folder to warm-start from (its
    weights and scalers; DAgger's rounds).

    ``stop_after`` ends the run after that many epochs as if interrupted (tests).
    """
    import torch  # optional: the train extra; inference never needs it

    d = cfg.dnn
    fields = INPUT_SETS[d.inputs]
    datasets = [Path(p) for p in (dataset if isinstance(dataset, list | tuple) else [dataset])]
    for p in datasets:
        check_dataset(p, fields)
    dev = resolve_device(device)
    ds_hashes = [dataset_hash(p) for p in datasets]
    init_meta = None
    if init is not None:
        init_meta = read_meta(Path(init))
        if init_meta.get("input_set") != d.inputs or init_meta.get("hidden") != list(d.hidden):
            raise ExoError(f"{init}: warm-start model has input set {init_meta.get('input_set')!r} "
                           f"and hidden {init_meta.get('hidden')}, the config "
                           f"{d.inputs!r} and {list(d.hidden)}")
    init_hash = model_hash(Path(init)) if init is not None else None
    key = train_key(cfg, ds_hashes[0] if len(ds_hashes) == 1 else ds_hashes, init_hash)
    ds_hash = "+".join(ds_hashes)
    plant = dataset_plant(datasets[0])
    with TRAIN.open(key, root, progress=progress) as stage:
        if (cached := stage.cached(force)) is not None:
            return stage.folder, cached
        work = stage.begin()
        torch.set_num_threads(d.threads or os.cpu_count() or 1)
        progress.start("loading data", 1)
        t_load = time.perf_counter()
        scalers = None
        if init_meta is not None:
            scalers = (Scaler.from_json(init_meta["input_scaler"]),
                       Scaler.from_json(init_meta["output_scaler"]))
        if d.data == "stream":
            tr, va, sx, sy, raw, envelope = prepare_stream(datasets, cfg, scalers, stage, dev)
        else:
            Xtr, Ytr, Xva, Yva, sx, sy, raw = prepare(datasets, cfg, scalers)
            envelope = input_envelope(Xtr, raw, seed=d.seed)
            tr = TensorRows(torch.from_numpy(Xtr).to(dev), torch.from_numpy(Ytr).to(dev))
            va = TensorRows(torch.from_numpy(Xva).to(dev), torch.from_numpy(Yva).to(dev))
        t_load = time.perf_counter() - t_load
        progress.advance(1)
        # (made once the data has been read: a damaged dataset leaves nothing behind)
        # a checkpoint of this very key is valid whatever the flags (CachedStage.work)
        work.mkdir(parents=True, exist_ok=True)

        torch.manual_seed(d.seed)
        model = build_mlp(input_width(d.inputs), list(d.hidden), 3).to(dev)
        opt = _optimizer(model, d)
        ckpt = work / "checkpoint.pt"
        if init is not None:
            model.load_state_dict(torch.load(Path(init) / "model.pt", map_location=dev,
                                             weights_only=True))
        history, start = load_training_state(ckpt, model, opt, dev)
        g = torch.Generator().manual_seed(d.seed)
        mse_pass = full_batch(model, d, dev)
        progress.start("epochs", d.epochs, start)
        wall0 = time.perf_counter()
        for epoch in range(start, d.epochs):
            if stop_after is not None and epoch >= start + stop_after:
                raise KeyboardInterrupt
            t0 = time.perf_counter()
            train_mse = _epoch(model, opt, tr, d, epoch, g, mse_pass)
            model.eval()
            val_mse = mse_pass(va, d.chunk_rows, False) if va.n else float("nan")
            dt = time.perf_counter() - t0
            history.append({"epoch": epoch + 1, "train_mse_pct": 100 * train_mse,
                            "val_mse_pct": 100 * val_mse, "seconds": dt})
            progress.advance(epoch + 1, train_mse_pct=100 * train_mse, val_mse_pct=100 * val_mse,
                             epoch_s=dt)
            if (epoch + 1) % d.checkpoint_every == 0 or epoch + 1 == d.epochs:
                save_checkpoint(ckpt, model, opt, history, epoch + 1)
        # Rprop reports the loss before its step: evaluate the final weights once more
        final_train = mse_pass(tr, d.chunk_rows, False)
        final_val = mse_pass(va, d.chunk_rows, False) if va.n else float("nan")
        # the last progress line is the final model's, as the summary (not the loss Rprop
        # saw before its last step)
        progress.note(f"final model: train {100 * final_train:.4f} %, validation "
                      f"{100 * final_val:.4f} % (the loss of epoch {d.epochs} above is the "
                      "one before its step)")
        meta = {
            "format": "exo-mlp-1", "hidden": list(d.hidden), "activation": d.activation,
            "input_set": d.inputs, "inputs": column_names(fields),
            "outputs": column_names(OUTPUT_FIELDS),
            "input_scaler": sx.to_json(), "output_scaler": sy.to_json(),
            # datasets and the warm start by content (exo.net.policy.model_hash: never a path)
            "dataset_hash": ds_hash, "init": init_hash, "input_envelope": envelope,
            "plant": plant,  # what the data's rollouts were made with (exo.net.policy.load_policy)
            # how the rows reach the trainer changes nothing in the model (tested bit for
            # bit), so it stays out of model.json and the model's hash
            "training": d.model_dump(mode="json", exclude={"data"}),
            "mse_definition": "100 * mean((y_hat - y)^2) on outputs scaled to [-1, 1]",
        }
        epoch_s = [h["seconds"] for h in history[start:]]
        own = {
            "device": dev, "dataset_hash": ds_hash, "datasets": [str(p) for p in datasets],
            "init_model": str(init) if init is not None else None, "train_samples": tr.n,
            "val_samples": va.n, "epochs": d.epochs, "data": d.data, "final_train_mse_pct": 100 * final_train,
            "final_val_mse_pct": 100 * final_val, "load_seconds": t_load,
            "epoch_seconds_median": float(np.median(epoch_s)) if epoch_s else None,
            "epoch_seconds_per_million": (float(np.median(epoch_s)) / (tr.n / 1e6)) if epoch_s else None,
            "train_wall_s": time.perf_counter() - wall0, "resumed_from_epoch": start,
            "threads": torch.get_num_threads(),
        }

        def build(tmp: Path) -> dict:
            save_model(tmp, model.cpu(), meta)
            (tmp / "history.json").write_text(json.dumps(history, indent=1))
            return own

        upstream = {"dataset": ds_hash, **({"init": init_hash} if init_hash else {})}
        # the manifest records every dnn field, those that stay out of the key included
        return stage.folder, stage.publish(build, upstream=upstream, cfg=cfg,
                                           config={"dnn": d.model_dump(mode="json")})
