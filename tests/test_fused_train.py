"""dnn.kernel: fused — the C training pass against float64 autograd, its tanh, its
independence of threads and chunks, training with it, and its place in the cache key."""

import ctypes
import json

import numpy as np
import pytest
import torch
from conftest import SMOKE
from test_train import synthetic_dataset

from exo.core.errors import ExoError
from exo.learn.fused_train import PART, FusedMlp, flops_per_row, library
from exo.learn.training import TensorRows, mse_full
from exo.net.network import build_mlp
from exo.pipeline.keys import train_key
from exo.pipeline.load import load_config
from stages import train


def _data(n: int, n_in: int = 12, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, n_in, generator=g) * 2 - 1, torch.rand(n, 3, generator=g) * 2 - 1)


def _grads(model) -> list[torch.Tensor]:
    return [p.grad.detach().clone() for p in model.parameters()]


def test_gradient_and_loss_against_float64_autograd():
    """The fused pass's loss and gradient against torch's autograd of the same net in
    float64 (an independent reference: another engine, 29 more bits).  The kernel sums in
    float32 within a block of 64 rows and in float64 across blocks, so its error is a few
    float32 roundings of each block's terms: measured ≤ 3e-6 of each gradient's largest
    entry; 2e-5 leaves room for another machine's vector width."""
    torch.manual_seed(1)
    X, Y = _data(9000)  # not a multiple of the block or the part: the tails are padded
    model = build_mlp(12, [50, 37, 50], 3)
    ref = build_mlp(12, [50, 37, 50], 3).double()
    ref.load_state_dict({k: v.double() for k, v in model.state_dict().items()})
    ref.zero_grad()
    want = mse_full(ref, TensorRows(X.double(), Y.double()), 4096, backward=True)
    got = FusedMlp(model, 2).mse(TensorRows(X, Y), 4096, backward=True)
    assert abs(got - want) <= 1e-6 * want
    for g, r in zip(_grads(model), _grads(ref), strict=True):
        assert g.dtype == torch.float32 and g.shape == r.shape
        assert float((g.double() - r).abs().max()) <= 2e-5 * float(r.abs().max())


def test_gradients_add_to_what_is_there_and_no_backward_leaves_them():
    """Like autograd, a backward pass adds to ``.grad``; a forward-only pass changes none."""
    X, Y = _data(3000)
    model = build_mlp(12, [20, 20], 3)
    fused = FusedMlp(model, 1)
    model.zero_grad(set_to_none=True)
    fused.mse(TensorRows(X, Y), 2048, backward=True)
    once = _grads(model)
    fused.mse(TensorRows(X, Y), 2048, backward=True)
    for a, b in zip(once, _grads(model), strict=True):
        assert torch.equal(2 * a, b)  # the same float32 value added to itself: exact
    fused.mse(TensorRows(X, Y), 2048, backward=False)
    for a, b in zip(once, _grads(model), strict=True):
        assert torch.equal(2 * a, b)


def test_the_same_bits_for_any_threads_and_chunk():
    """Parts of PART rows, summed in row order: 1 or 3 threads, chunks of 1024 or 16384
    rows, give the same loss and gradient bit for bit."""
    X, Y = _data(3 * PART + 777)
    model = build_mlp(12, [50, 50, 50], 3)
    seen = []
    for threads, chunk in ((1, 16384), (3, 16384), (2, 1024)):
        model.zero_grad(set_to_none=True)
        loss = FusedMlp(model, threads).mse(TensorRows(X, Y), chunk, backward=True)
        seen.append((loss, _grads(model)))
    for loss, grads in seen[1:]:
        assert loss == seen[0][0]
        assert all(torch.equal(a, b) for a, b in zip(grads, seen[0][1], strict=True))


def test_the_kernels_tanh_against_the_float64_one():
    """Its own exp (Cody–Waite reduction, a degree-7 polynomial, as expm1): absolute error
    ≤ 2e-7 (measured 1.5e-7; float32's spacing near 1 is 6e-8) over [-12, 12], relative
    ≤ 1e-6 on tiny arguments (where e^2x - 1 would cancel), NaN stays NaN."""
    lib = library()
    v = np.concatenate([np.linspace(-12, 12, 200_001), np.geomspace(1e-30, 1e-3, 1000),
                        -np.geomspace(1e-30, 1e-3, 1000)]).astype(np.float32)
    w = v.copy()
    lib.exo_block_tanh(w.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), len(w))
    exact = np.tanh(v.astype(np.float64))
    assert np.abs(w - exact).max() <= 2e-7
    tiny = np.abs(v) < 1e-3
    assert (np.abs(w[tiny] - exact[tiny]) <= 1e-6 * np.abs(exact[tiny])).all()
    nan = np.array([np.nan, 1.0], np.float32)
    lib.exo_block_tanh(nan.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), 2)
    assert np.isnan(nan[0]) and abs(nan[1] - np.tanh(1.0)) < 2e-7


def test_flops_per_row_counts_the_products():
    """12→50→50→50→3: forward 5,750 multiply-adds, weight gradients as many, the
    backward's data gradients all but the first layer's 600: 2 × 16,650 flops."""
    assert flops_per_row([12, 50, 50, 50, 3]) == 2 * (5750 + 5750 + 5150)


def test_training_with_the_fused_kernel_follows_the_reference(root, tmp_path):
    """Rprop on the same data and seed: the fused pass gives another model (its own
    cache key) whose losses follow torch's.  Rprop steps on the gradient's sign, so
    float32 differences part the runs slowly: measured 1e-5 relative on the final
    training MSE after 100 epochs of the smoke data; 2 % is a loose bound after 60 that
    still catches a wrong gradient (which would not learn: the untrained net's MSE is
    about 100 × the trained one's)."""
    ds = tmp_path / "synthetic.h5"
    synthetic_dataset(ds, n_runs=4, n=1500)
    runs = {}
    for kernel in ("torch", "fused"):
        cfg = load_config(SMOKE, ["dnn.epochs=60", f"dnn.kernel={kernel}"])
        folder, m = train.run(cfg, dataset=ds, root=root)
        runs[kernel] = (folder, m, json.loads((folder / "history.json").read_text()))
    (ft, mt, ht), (ff, mf, hf) = runs["torch"], runs["fused"]
    assert ft != ff
    assert abs(hf[0]["train_mse_pct"] - ht[0]["train_mse_pct"]) <= 1e-5 * ht[0]["train_mse_pct"]
    assert mf["final_train_mse_pct"] < ht[0]["train_mse_pct"] / 20
    rel = abs(mf["final_train_mse_pct"] - mt["final_train_mse_pct"]) / mt["final_train_mse_pct"]
    assert rel <= 0.02, (mf["final_train_mse_pct"], mt["final_train_mse_pct"])


def test_the_default_kernel_keeps_every_older_key():
    """dnn.kernel: torch is what every model was trained with before the field existed:
    it stays out of the key; fused is another model."""
    base = load_config(SMOKE)
    same = load_config(SMOKE, ["dnn.kernel=torch"])
    other = load_config(SMOKE, ["dnn.kernel=fused"])
    assert train_key(base, "d") == train_key(same, "d") != train_key(other, "d")


def test_the_fused_kernel_refuses_a_gpu_and_other_nets(tmp_path):
    from exo.learn.training import full_batch

    cfg = load_config(SMOKE, ["dnn.kernel=fused"])
    model = build_mlp(12, [8], 3)
    with pytest.raises(ExoError, match=r"dnn\.kernel: fused runs on the CPU"):
        full_batch(model, cfg.dnn, "cuda")
    with pytest.raises(ValueError, match="Linear/Tanh"):
        FusedMlp(torch.nn.Sequential(torch.nn.Linear(12, 8), torch.nn.ReLU(),
                                     torch.nn.Linear(8, 3)))
    with pytest.raises(ValueError, match="512 wide"):
        FusedMlp(build_mlp(12, [600], 3))
