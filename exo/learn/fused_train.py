"""The training pass in one C sweep (``dnn.kernel: fused``, ``csrc/mlpgrad.c``).

:meth:`FusedMlp.mse` is :func:`exo.learn.training.mse_full` for a tanh MLP
(:func:`exo.net.network.build_mlp`): the full-batch mean squared error over every row, and when
asked its gradient added to each parameter's ``.grad``, as torch's autograd would.  The
rows are cut into parts of :data:`PART` rows, each summed by its own call (ctypes lets go
of the GIL, so threads run parts side by side), and the parts are added in row order: the
gradient is the same bit for bit whatever the number of threads or the chunk size.
torch's path (``dnn.kernel: torch``) stays the reference: the two agree to float32
rounding, not to the last bit (another order of sums), so Rprop, which follows the
gradient's sign, takes runs apart by small amounts over many epochs (docs/training.md).
"""

from __future__ import annotations

import ctypes
import time
from concurrent.futures import ThreadPoolExecutor
from ctypes import POINTER, c_double, c_float, c_int, c_long
from functools import cache
from itertools import pairwise

import numpy as np

from exo.native.cbuild import CSRC, load_library

SOURCE = CSRC / "mlpgrad.c"
BLOCK = 96  # EXO_RB in mlpgrad.c
MAX_WIDTH = 512  # EXO_MAXW
PART = 4608
"""Rows of one call: the unit the gradient is summed in (48 blocks)."""


@cache
def library() -> ctypes.CDLL:
    """The kernel's library, built (or found in the cache) and checked once per process."""
    lib = load_library([], "train-kernels", (SOURCE,), fast=True)
    f = lib.exo_mlp_grad
    f.argtypes = [c_int, POINTER(c_int), POINTER(c_float), POINTER(c_float), POINTER(c_float),
                  c_long, c_float, POINTER(c_double), POINTER(c_double), POINTER(c_float)]
    f.restype = c_int
    lib.exo_block_tanh.argtypes = [POINTER(c_float), c_int]
    lib.exo_block_tanh.restype = None
    lib.exo_fma_peak.argtypes = [c_long]
    lib.exo_fma_peak.restype = c_float
    return lib


def flops_per_row(sizes: list[int]) -> int:
    """Multiply-adds of one row's forward and backward pass, 2 flops each: the forward's
    and the weight gradient's products for every layer, the backward's for every layer
    but the first (the elementwise work, tanh included, is not counted)."""
    macs = [a * b for a, b in pairwise(sizes)]
    return 2 * (2 * sum(macs) + sum(macs[1:]))


def fma_peak(threads: int, seconds: float = 0.3) -> float:
    """The float32 FLOP/s of ``threads`` threads each running :c:func:`exo_fma_peak`."""
    lib = library()
    n = 1 << 16
    while True:  # size one call to about ``seconds``
        t0 = time.perf_counter()
        lib.exo_fma_peak(n)
        dt = time.perf_counter() - t0
        if dt > seconds / 4:
            break
        n *= 4
    n = int(n * seconds / dt)
    with ThreadPoolExecutor(threads) as pool:
        t0 = time.perf_counter()
        list(pool.map(lambda _: lib.exo_fma_peak(n), range(threads)))
        dt = time.perf_counter() - t0
    return threads * n * 128 * 2 / dt


def _p(a: np.ndarray, t):
    return a.ctypes.data_as(POINTER(t))


def linear_layers(model) -> list:
    """The model's ``nn.Linear`` layers, checked to be build_mlp's: Linear, Tanh, ...,
    Linear (a ValueError otherwise)."""
    import torch.nn as nn  # torch is there whenever a model is trained

    mods = list(model)
    lin = mods[0::2]
    if (not all(isinstance(m, nn.Linear) for m in lin)
            or not all(isinstance(m, nn.Tanh) for m in mods[1::2]) or len(mods) % 2 != 1):
        raise ValueError("dnn.kernel: fused runs a Linear/Tanh stack (exo.net.network.build_mlp)")
    if max(m.in_features for m in lin) > MAX_WIDTH or max(m.out_features for m in lin) > MAX_WIDTH:
        raise ValueError(f"dnn.kernel: fused runs layers up to {MAX_WIDTH} wide")
    return lin


class FusedMlp:
    """The C pass bound to one model and a number of threads."""

    def __init__(self, model, threads: int = 1):
        self.model = model
        self.layers = linear_layers(model)
        self.lib = library()
        self.threads = max(1, int(threads))
        sizes = [self.layers[0].in_features] + [m.out_features for m in self.layers]
        self.sizes = np.array(sizes, np.int32)
        self.n_par = sum(m.weight.numel() + m.bias.numel() for m in self.layers)
        work = (len(self.layers) + 3) * MAX_WIDTH * BLOCK + 8 * self.n_par
        self.work = [np.zeros(work, np.float32) for _ in range(self.threads)]
        self.pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    def params(self) -> np.ndarray:
        """The parameters in the kernel's layout (per layer W row-major, then b), float32."""
        return np.concatenate([np.concatenate([m.weight.detach().cpu().numpy().ravel(),
                                               m.bias.detach().cpu().numpy().ravel()])
                               for m in self.layers]).astype(np.float32)

    def _part(self, t: int, par, X, Y, scale: float, grad, loss) -> None:
        code = self.lib.exo_mlp_grad(
            len(self.layers), _p(self.sizes, c_int), _p(par, c_float), _p(X, c_float),
            _p(Y, c_float), X.shape[0], scale, None if grad is None else _p(grad, c_double),
            _p(loss, c_double), _p(self.work[t], c_float))
        if code:
            raise RuntimeError("exo_mlp_grad refused the network's sizes")

    def _chunk(self, par, X, Y, scale: float, backward: bool) -> tuple[float, np.ndarray | None]:
        """One chunk's loss and gradient, its parts run over the threads (thread t: parts
        t, t + threads, ..., each with its own work buffer) and added in row order."""
        cuts = list(range(0, X.shape[0], PART))
        grads = [np.zeros(self.n_par) if backward else None for _ in cuts]
        losses = [np.zeros(1) for _ in cuts]

        def run(t: int) -> None:
            for j in range(t, len(cuts), self.threads):
                a = cuts[j]
                self._part(t, par, X[a:a + PART], Y[a:a + PART], scale, grads[j], losses[j])

        if self.pool is None or len(cuts) == 1:
            for j, a in enumerate(cuts):
                self._part(0, par, X[a:a + PART], Y[a:a + PART], scale, grads[j], losses[j])
        else:
            list(self.pool.map(run, range(self.threads)))
        grad = None
        if backward:
            grad = grads[0].copy()
            for g in grads[1:]:
                grad += g
        return float(sum(float(v[0]) for v in losses)), grad

    def mse(self, data, chunk: int, backward: bool) -> float:
        """``mse_full``'s value, and its gradient added to the parameters' ``.grad``.

        The rows are read in chunks of ``chunk`` rounded up to a multiple of :data:`PART`
        and cut into parts of :data:`PART` rows; each part is summed by one call into its
        own buffers and the parts are added in row order, so the result is the same
        whatever the number of threads or the chunk size."""
        import torch  # torch is there whenever a model is trained

        par = self.params()
        chunk = -(-chunk // PART) * PART  # parts start at multiples of PART: same cuts for any chunk
        n, n_out = data.n, int(self.sizes[-1])
        scale = 1.0 / (n * n_out)
        total = np.zeros(self.n_par, np.float64) if backward else None
        loss = 0.0
        for xb, yb in data.chunks(chunk):
            X = np.ascontiguousarray(xb.detach().cpu().numpy(), np.float32)
            Y = np.ascontiguousarray(yb.detach().cpu().numpy(), np.float32)
            part_loss, part_grad = self._chunk(par, X, Y, scale, backward)
            loss += part_loss
            if backward:
                total += part_grad
        if backward:
            at = 0
            for m in self.layers:
                for p in (m.weight, m.bias):
                    k = p.numel()
                    part = torch.from_numpy(total[at:at + k].astype(np.float32)).view_as(p)
                    p.grad = part.clone() if p.grad is None else p.grad + part
                    at += k
        return loss / (n * n_out)
