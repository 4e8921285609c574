"""Compiled (or interpreted) evaluation of the loop's CasADi functions.

:func:`load_kernels` returns a :class:`Kernels` bundle whose functions all share one
calling convention: fill ``fn.inputs[i][:]``, call ``fn()``, read ``fn.outputs[j]``.  The
buffers are allocated once, so the hot loop makes one foreign call per function and no
allocation.

Compiled mode generates C for every function, adds the hand-written C
(:data:`LOOP_SOURCES`: the Gauss–Newton SQP driver ``csrc/gnsqp.c``, the learned controllers
``csrc/policy.c`` and the closed loop ``csrc/loop.c``) and builds one shared library,
cached under ``<artifacts>/kernels/<hash>/`` and loaded only when it can be trusted
(:mod:`exo.native.cbuild`), so it is built once per structure (substeps, horizons) and machine
kind, never per body or per process.  Without a C compiler, interpreted mode calls the
same CasADi functions directly (about 20–30 µs per call) after a warning.
"""

from __future__ import annotations

import ctypes
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from exo.model.dynamics import (
    build_human_step,
    build_observe,
    build_plant_step,
    build_world_sense,
    build_world_step,
)
from exo.native.cbuild import CSRC, CompilerMissing, compile_functions, find_compiler, load_at
from exo.native.layout import (
    CPL_OUT,
    HYBRID_OUT,
    LINE_SEARCH,
    NMPC_OBSERVER,
    NMPC_OUT,
    NMPC_STAT,
    NMPC_STEP,
    OBS,
    PI_PAR,
    c_header,
    c_structs,
)
from exo.nmpc.problem import NmpcSpec, build_nmpc_observer, build_nmpc_residual, build_nmpc_target

LOOP_SOURCES = (CSRC / "boxqp.h", CSRC / "gn.h", CSRC / "gnsqp.c", CSRC / "policy.c", CSRC / "loop.c")


class _Call:
    """Buffers and one call of a function (compiled or interpreted)."""

    def __init__(self, fn: ca.Function):
        self.name = fn.name()
        self.inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.arg = dict(zip(fn.name_in(), self.inputs, strict=True))
        """Input buffers by name (views of ``inputs``)."""
        self.res = dict(zip(fn.name_out(), self.outputs, strict=True))
        """Output buffers by name (views of ``outputs``)."""


class InterpretedCall(_Call):
    def __init__(self, fn: ca.Function):
        super().__init__(fn)
        self._fn = fn

    def __call__(self) -> None:
        res = self._fn.call(self.inputs)
        for buf, val in zip(self.outputs, res, strict=True):
            buf[:] = val.nonzeros()


class CompiledCall(_Call):
    def __init__(self, fn: ca.Function, lib: ctypes.CDLL):
        super().__init__(fn)
        work = getattr(lib, f"{self.name}_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        work.argtypes = [ctypes.POINTER(ctypes.c_longlong)] * 4
        work(*(ctypes.byref(s) for s in sz))
        n_arg, n_res, n_iw, n_w = (max(int(s.value), 1) for s in sz)
        self._iw = np.zeros(n_iw, dtype=np.int64)
        self._w = np.zeros(n_w)
        args = [b.ctypes.data for b in self.inputs] + [None] * (n_arg - len(self.inputs))
        ress = [b.ctypes.data for b in self.outputs] + [None] * (n_res - len(self.outputs))
        self._arg = (ctypes.c_void_p * n_arg)(*args)
        self._res = (ctypes.c_void_p * n_res)(*ress)
        f = getattr(lib, self.name)
        f.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                      ctypes.c_int]
        f.restype = ctypes.c_int
        self._f = f
        self._iw_p = self._iw.ctypes.data
        self._w_p = self._w.ctypes.data

    def __call__(self) -> None:
        self._f(self._arg, self._res, self._iw_p, self._w_p, 0)

    def native(self) -> tuple[int, int, int, int]:
        """The addresses the loop calls it with: its argument and result pointer arrays,
        its integer and real work (``exo_fn`` in csrc/loop.c)."""
        return ctypes.addressof(self._arg), ctypes.addressof(self._res), self._iw_p, self._w_p


@dataclass
class Kernels:
    """The loop's functions, all with the same call convention (see the module doc)."""

    mode: str  # "compiled" or "interpreted"
    substeps: int
    prediction_horizon: int
    control_horizon: int
    plant_step: _Call
    human_step: _Call
    observe: _Call
    nmpc_rj: _Call
    nmpc_target: _Call
    nmpc_observer: _Call
    world_step: _Call
    world_sense: _Call
    lib: ctypes.CDLL | None = None
    library: str | None = None
    """The compiled library's file (None: interpreted): two bundles with the same file share
    one loop (exo.native.compiled_loop)."""


def _functions(substeps: int, P: int, M: int) -> list[ca.Function]:
    return [build_plant_step(substeps), build_human_step(substeps), build_observe(),
            build_nmpc_residual(P, M), build_nmpc_target(), build_nmpc_observer(),
            build_world_step(substeps), build_world_sense()]


def _io_indices(tag: str, f: ca.Function) -> list[str]:
    """``#define EXO_<tag>_<NAME> i`` for each input and output of ``f`` (the loop writes
    and reads them through the function's argument and result arrays), and the size of
    each input as ``EXO_<tag>_<NAME>_SIZE``."""
    out = [f"#define EXO_{tag}_{n.upper()} {i}" for i, n in enumerate(f.name_in())]
    out += [f"#define EXO_{tag}_{n.upper()}_SIZE {f.nnz_in(i)}" for i, n in enumerate(f.name_in())]
    return out + [f"#define EXO_{tag}_{n.upper()} {i}" for i, n in enumerate(f.name_out())]


def work_defines(tag: str, f: ca.Function) -> list[str]:
    """``#define``s of a generated function's argument, result and work sizes (``TAG_SZ_ARG``,
    ``_RES``, ``_IW``, ``_W``), for C that calls it with arrays of its own."""
    return [f"#define {tag}_SZ_ARG {f.sz_arg()}", f"#define {tag}_SZ_RES {f.sz_res()}",
            f"#define {tag}_SZ_IW {f.sz_iw()}", f"#define {tag}_SZ_W {f.sz_w()}"]


def _nmpc_dims(funcs: list[ca.Function], P: int, M: int) -> str:
    rj, tg, ob = funcs[3], funcs[4], funcs[5]
    dims = [f"#define EXO_NZ {3 * M}", f"#define EXO_NR {6 * P + 3 * M}"]
    for tag, f in (("RJ", rj), ("TG", tg), ("OB", ob)):
        dims += work_defines(f"EXO_{tag}", f)
    plant, world = funcs[0], funcs[6]
    # the loop (csrc/loop.c) drives plant_step and world_step through the same indices:
    # their leading inputs (xh, xr, tfelt, t0, h, ref, u) and the plant's outputs
    if (world.name_in()[:7] != plant.name_in()[:7]
            or world.name_out()[:len(plant.name_out())] != plant.name_out()):
        raise RuntimeError("plant_step and world_step no longer share their leading inputs")
    dims += _io_indices("PS", world) + _io_indices("WS", funcs[7])
    return ("\n".join(dims) + "\n" + c_header(NMPC_STAT, NMPC_STEP, NMPC_OUT, NMPC_OBSERVER,
                                                 OBS, PI_PAR, HYBRID_OUT, CPL_OUT,
                                                 constants=LINE_SEARCH)
            + c_structs())


def library_cached(substeps: int, P: int, M: int, root: Path | None = None) -> bool:
    """Whether the loop's library for this structure is already compiled and matches its
    build record (the check generates the source to hash it, ~1 s, and writes nothing; a
    library that does not match is rebuilt by the next load; :class:`UnsafeFolder` when the
    cache's folders can be written by others)."""
    if find_compiler() is None:
        return True  # nothing to compile: the interpreted kernels load at once
    funcs = _functions(substeps, P, M)
    return compile_functions(funcs, "kernels", LOOP_SOURCES, _nmpc_dims(funcs, P, M),
                             root, dry_run=True) is not None


def build_library(substeps: int, P: int, M: int, root: Path | None = None) -> Path:
    """Generate, compile and cache the loop's shared library; return its path."""
    funcs = _functions(substeps, P, M)
    return compile_functions(funcs, "kernels", LOOP_SOURCES, _nmpc_dims(funcs, P, M), root)


@lru_cache(maxsize=8)
def load_kernels(substeps: int, P: int, M: int, mode: str = "auto") -> Kernels:
    """The loop's functions for this structure; ``mode`` is ``auto|compiled|interpreted``."""
    funcs = _functions(substeps, P, M)
    lib = None
    if mode in ("auto", "compiled"):
        try:
            lib, path = load_at(funcs, "kernels", LOOP_SOURCES, _nmpc_dims(funcs, P, M), None)
        except CompilerMissing:
            if mode == "compiled":
                raise
            warnings.warn("exo: no C compiler found; the NMPC runs interpreted "
                          "(about 50x slower). Install gcc for the compiled solver.",
                          RuntimeWarning, stacklevel=2)
    if lib is None:
        calls = [InterpretedCall(f) for f in funcs]
        return Kernels("interpreted", substeps, P, M, *calls)
    calls = [CompiledCall(f, lib) for f in funcs]
    return Kernels("compiled", substeps, P, M, *calls, lib=lib, library=str(path))


def kernels_for(cfg, mode: str | None = None) -> Kernels:
    """The loop's functions for a resolved config: its plant's substeps, its NMPC's horizons,
    ``mode`` (default ``nmpc.solver``)."""
    return kernels_of(NmpcSpec.from_config(cfg), mode)


def kernels_of(spec: NmpcSpec, mode: str | None = None) -> Kernels:
    """The loop's functions for an NMPC as resolved (:class:`exo.nmpc.problem.NmpcSpec`)."""
    n = spec.nmpc
    return load_kernels(spec.substeps, n.prediction_horizon, n.control_horizon, mode or n.solver)
