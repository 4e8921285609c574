"""`exo train`: learning, saving/reloading, the fast inference paths, resume, bad input."""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from conftest import SMOKE, run_exo

from exo.core.errors import ExoError
from exo.data.dataset import write_dataset
from exo.data.plan import RunSpec
from exo.net.network import build_mlp, load_model
from exo.net.policy import CPolicy, NumpyPolicy
from exo.pipeline.load import load_config
from stages import train


def synthetic_dataset(path: Path, n_runs: int = 8, n: int = 2500, seed: int = 0) -> None:
    """A dataset in gen-data's layout whose target is a known smooth function of the
    inputs (not the NMPC): T_R = (sin θ1 + T_int1/40, θ̇2 θ2, tanh(T_intd3/30)) · 50."""
    rng = np.random.default_rng(seed)
    cfg = load_config(SMOKE)
    specs, shards = [], {}
    for r in range(n_runs):
        specs.append(RunSpec(r, 0, 60.0 + 10 * (r % 2), 1.7, 1.5, 0.002, r, n))
        th = rng.uniform([0.8, 0, -2], [1.6, 2, 0], (n, 3)).astype(np.float32)
        dth = rng.uniform(-2, 2, (n, 3)).astype(np.float32)
        ti, tid = (rng.uniform(-60, 60, (n, 3)).astype(np.float32) for _ in range(2))
        y = 50 * np.stack([np.sin(th[:, 0]) + ti[:, 0] / 40, dth[:, 1] * th[:, 1],
                           np.tanh(tid[:, 2] / 30)], axis=1).astype(np.float32)
        shards[r] = {"theta_r": th, "dtheta_r": dth, "T_int": ti, "T_intd": tid, "T_R": y,
                     "T_R_prev": np.zeros_like(y), "t": np.arange(n, dtype=np.float32),
                     "control_step": np.full(n, 0.002, np.float32),
                     "run_id": np.full(n, r, np.int32), "solver_status": np.zeros(n, np.int8),
                     "solver_iterations": np.ones(n, np.int16),
                     "solver_time": np.zeros(n, np.float32),
                     "_outcome": np.array("ok"), "_reason": np.array("")}
    write_dataset(path, specs, shards, cfg, "synthetic")


def test_learns_a_known_smooth_function(root, tmp_path):
    """Rprop, full batch, 3×50 tanh: a smooth 12→3 map is learned to a small error
    (measured ≈ 0.05 %; an untrained net sits near 30 %)."""
    ds = tmp_path / "synthetic.h5"
    synthetic_dataset(ds)
    cfg = load_config(SMOKE, ["dnn.epochs=250", "dnn.val_fraction=0.25"])
    folder, m = train.run(cfg, dataset=ds, root=root)
    hist = json.loads((folder / "history.json").read_text())
    assert hist[0]["train_mse_pct"] > 10
    assert m["final_train_mse_pct"] < 0.3 and m["final_val_mse_pct"] < 0.5, m
    assert m["val_samples"] == 2 * 2500  # whole runs only


def test_smoke_pipeline_through_the_cli_and_reload(root):
    def exo(*args):
        return run_exo(*args, root=root)

    assert exo("gen-data", "--config", str(SMOKE), "--workers", "2").returncode == 0
    p = exo("train", "--config", str(SMOKE))
    assert p.returncode == 0, p.stderr
    folder = next(f for f in (root / "train").iterdir() if not f.name.startswith("."))
    hist = json.loads((folder / "history.json").read_text())
    assert len(hist) == 20 and hist[-1]["train_mse_pct"] < 0.5 * hist[0]["train_mse_pct"]
    assert np.isfinite(hist[-1]["val_mse_pct"])
    meta = json.loads((folder / "model.json").read_text())
    assert meta["inputs"][0] == "theta_r[ankle]" and len(meta["inputs"]) == 12

    model, meta = load_model(folder)  # weights_only=True inside
    x = torch.randn(64, 12) * 0.5
    state = torch.load(folder / "model.pt", weights_only=True)
    fresh = build_mlp(12, [50, 50, 50], 3)
    fresh.load_state_dict(state)
    torch.testing.assert_close(model(x), fresh(x), rtol=0, atol=0)

    # raw-input policies against torch on scaled data: fold the scalers by hand here
    sx, sy = (np.asarray(meta[k]["lo"]) for k in ("input_scaler", "output_scaler"))
    hx, hy = (np.asarray(meta[k]["hi"]) for k in ("input_scaler", "output_scaler"))
    with h5py.File(next((root / "gen-data").glob("*/dataset.h5"))) as f:
        cols = ("theta_r", "dtheta_r", "T_int", "T_intd")
        raw = np.concatenate([f["samples"][k][:200] for k in cols], axis=1)
    xs = torch.from_numpy((2 * (raw - sx) / (hx - sx) - 1).astype(np.float32))
    with torch.no_grad():
        ref = (model(xs).numpy().astype(np.float64) + 1) / 2 * (hy - sy) + sy
    pol = NumpyPolicy(state, meta)
    # float32 torch vs float64 numpy: ~1e-6 relative on the hidden units, × output range
    tol = 1e-4 * np.max(hy - sy)
    np.testing.assert_allclose(pol(raw), ref, atol=tol)
    fast = CPolicy(pol)
    for i in range(0, 200, 37):
        fast.x[:] = raw[i]
        fast()
        np.testing.assert_allclose(fast.y, pol(raw[i]), atol=1e-9)
        np.testing.assert_allclose(fast.y, ref[i], atol=tol)


def test_resume_after_interruption_gives_the_same_history(root, tmp_path_factory, tmp_path):
    ds = tmp_path / "synthetic.h5"
    synthetic_dataset(ds, n_runs=4, n=1000)
    cfg = load_config(SMOKE, ["dnn.epochs=12", "dnn.checkpoint_every=5", "dnn.threads=1"])
    with pytest.raises(KeyboardInterrupt):
        train.run(cfg, dataset=ds, root=root, stop_after=7)
    folder, resumed = train.run(cfg, dataset=ds, root=root)
    assert resumed["resumed_from_epoch"] == 5
    other = tmp_path_factory.mktemp("straight")
    folder2, _straight = train.run(cfg, dataset=ds, root=other)
    h1 = [(h["train_mse_pct"], h["val_mse_pct"]) for h in json.loads((folder / "history.json").read_text())]
    h2 = [(h["train_mse_pct"], h["val_mse_pct"]) for h in json.loads((folder2 / "history.json").read_text())]
    assert h1 == h2 and len(h1) == 12


def test_bad_input_one_clear_line(root, tmp_path):
    cfg = load_config(SMOKE)
    ds = tmp_path / "missing_field.h5"
    synthetic_dataset(ds, n_runs=2, n=100)
    with h5py.File(ds, "a") as f:
        del f["samples/T_intd"]
    with pytest.raises(ExoError, match=r"missing_field.h5: dataset has no field samples/T_intd"):
        train.run(cfg, dataset=ds, root=root)
    with pytest.raises(ExoError, match="dataset not found"):
        train.run(cfg, dataset=tmp_path / "nope.h5", root=root)
    # a checkpoint whose weights do not fit the architecture in model.json
    bad = tmp_path / "model"
    bad.mkdir()
    torch.save(build_mlp(12, [20, 20], 3).state_dict(), bad / "model.pt")
    scaler = {"lo": [0.0] * 12, "hi": [1.0] * 12}
    (bad / "model.json").write_text(json.dumps({
        "inputs": ["x"] * 12, "outputs": ["y"] * 3, "hidden": [50, 50, 50], "input_set": "paper",
        "input_scaler": scaler, "output_scaler": {"lo": [0.0] * 3, "hi": [1.0] * 3}}))
    with pytest.raises(ExoError, match=r"its weights are a 12 → 20 → 20 → 3 network, "
                                         r"model\.json says .*50.*: the model's files disagree"):
        load_model(bad)
    if not torch.cuda.is_available():
        p = run_exo("train", "--config", SMOKE, "--device", "cuda", root=root)
        assert p.returncode == 2
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and "--device: cuda is not available" in lines[0], p.stderr


def test_streamed_training_equals_in_memory_training(pipeline, tmp_path):
    """dnn.data: stream reads the scaled rows from files a chunk at a time; the same float32
    operations in the same order must give the in-memory model bit for bit (weights,
    scalers, envelope, every epoch's MSE), and the same train key."""
    from exo.net.network import read_meta
    from exo.pipeline.keys import train_key

    cfg = load_config(SMOKE, ["dnn.epochs=8", "dnn.chunk_rows=1024"])  # several chunks
    streamed = load_config(SMOKE, ["dnn.epochs=8", "dnn.chunk_rows=1024", "dnn.data=stream"])
    assert train_key(cfg, "h") == train_key(streamed, "h")
    mem, m1 = train.run(cfg, dataset=pipeline["dataset"], root=tmp_path / "memory")
    st, m2 = train.run(streamed, dataset=pipeline["dataset"], root=tmp_path / "stream")
    assert m2["data"] == "stream" and m1["train_samples"] == m2["train_samples"]
    assert (mem / "model.pt").read_bytes() == (st / "model.pt").read_bytes()
    # model.json names no path (its dataset by content hash): the two are equal whole
    assert read_meta(mem) == read_meta(st)
    h1 = json.loads((mem / "history.json").read_text())
    h2 = json.loads((st / "history.json").read_text())
    assert [(h["train_mse_pct"], h["val_mse_pct"]) for h in h1] == \
        [(h["train_mse_pct"], h["val_mse_pct"]) for h in h2]
    assert not (st.with_name(st.name + ".partial")).exists()  # the row files went with it


def test_streaming_refuses_a_mini_batch_optimizer():
    with pytest.raises(ExoError, match=r"dnn\.data"):
        load_config(SMOKE, ["dnn.data=stream", "dnn.optimizer=adam"])


@pytest.mark.parametrize("chunk", [7, 2500, 4096, 1 << 16])
def test_dataset_written_in_chunks_reads_back_whole(tmp_path, monkeypatch, chunk):
    """The writer buffers each column into whole chunks (runs straddle chunk boundaries
    at 7 and 4096 rows, align with them at 2500, fit in one at 65536): every layout reads
    back as the runs' columns concatenated in plan order, under one content hash."""
    import exo.data.dataset as dataset

    monkeypatch.setattr(dataset, "CHUNK_ROWS", chunk)
    path = tmp_path / f"d{chunk}.h5"
    synthetic_dataset(path, n_runs=5, n=2500)
    ref = tmp_path / "ref.h5"
    monkeypatch.setattr(dataset, "CHUNK_ROWS", 1 << 20)  # one chunk: written in one go
    synthetic_dataset(ref, n_runs=5, n=2500)
    with h5py.File(path) as a, h5py.File(ref) as b:
        assert a.attrs["content_hash"] == b.attrs["content_hash"]
        for name in b["samples"]:
            np.testing.assert_array_equal(a["samples"][name][()], b["samples"][name][()])
        assert a["samples/T_R"].chunks[0] == min(chunk, 5 * 2500)


def test_a_model_is_named_by_its_content_not_its_store(pipeline, tmp_path):
    """The same training in another store (the dataset copied there, a different
    EXO_ARTIFACTS) gives the same model hash and so the same evaluate key: model.json names
    its dataset by content hash, never by path (training is deterministic bit for bit, so
    the weights are the same too)."""
    import shutil

    from conftest import fresh_root

    from exo.net.policy import model_hash
    from exo.pipeline.keys import evaluate_key
    from exo.pipeline.load import load_config

    other = fresh_root(tmp_path / "elsewhere")
    data = pipeline["dataset"].parent
    shutil.copytree(data, other / "gen-data" / data.name)
    p = run_exo("train", "--config", SMOKE, root=other)
    assert p.returncode == 0, p.stderr
    model = other / "train" / pipeline["model"].name
    meta = json.loads((model / "model.json").read_text())
    assert str(other) not in json.dumps(meta) and str(pipeline["root"]) not in json.dumps(meta)
    assert model_hash(model) == model_hash(pipeline["model"])
    cfg = load_config(SMOKE)
    assert evaluate_key(cfg, model) == evaluate_key(cfg, pipeline["model"])


def test_the_model_hash_leaves_out_paths_an_older_model_json_holds(tmp_path):
    """A model.json from before content addressing names its dataset by path: the hash
    ignores that field (two copies that differ only there hash alike), and anything else
    in it still moves the hash."""
    from exo.net.policy import model_hash

    def folder(name, meta):
        f = tmp_path / name
        f.mkdir()
        (f / "model.json").write_text(json.dumps(meta))
        (f / "model.pt").write_bytes(b"weights")
        return f

    a = folder("a", {"dataset": "artifacts/gen-data/k/dataset.h5", "dataset_hash": "h", "hidden": [5]})
    b = folder("b", {"hidden": [5], "dataset_hash": "h", "dataset": "/elsewhere/dataset.h5"})
    c = folder("c", {"hidden": [6], "dataset_hash": "h", "dataset": "/elsewhere/dataset.h5"})
    assert model_hash(a) == model_hash(b) != model_hash(c)
    # an older warm start named by path hashes as none; a content hash stays in
    d = folder("d", {"hidden": [5], "dataset_hash": "h", "init": "artifacts/train/0123"})
    e = folder("e", {"hidden": [5], "dataset_hash": "h", "init": None})
    f = folder("f", {"hidden": [5], "dataset_hash": "h", "init": "0123456789abcdef"})
    assert model_hash(d) == model_hash(e) != model_hash(f)
