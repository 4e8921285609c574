"""Compiled (or interpreted) evaluation of the loop's CasADi functions.

:func:`load_kernels` returns a :class:`Kernels` bundle whose functions all share one
calling convention: fill ``fn.inputs[i][:]``, call ``fn()``, read ``fn.outputs[j]``.  The
buffers are allocated once, so the hot loop makes one foreign call per function and no
allocation.

Compiled mode generates C for every function with CasADi's ``CodeGenerator``, adds the
hand-written Gauss–Newton SQP driver (``csrc/gnsqp.c``) and builds one shared library.
The library is cached under ``<artifacts>/kernels/<hash>/`` where the hash covers the
generated source, the driver, the compiler command and CasADi's version, so it is built
once per structure (substeps, horizons), never per body or per process.  The build
writes into a temporary folder that is renamed into place, so a crash leaves no half
library that looks finished.  Without a C compiler, interpreted mode calls the same
CasADi functions directly (about 20–30 µs per call) after a warning.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from exo.artifacts import artifacts_root
from exo.dynamics import build_human_step, build_observe, build_plant_step
from exo.errors import ExoError
from exo.layout import LINE_SEARCH, NMPC_OUT, NMPC_STAT, NMPC_STEP, c_header
from exo.nmpc_problem import build_nmpc_residual, build_nmpc_target

CSRC = Path(__file__).parent / "csrc"
CFLAGS = ["-O2", "-fPIC", "-shared", "-std=c99"]


def find_compiler() -> str | None:
    cc = os.environ.get("CC") or "cc"
    return shutil.which(cc) or shutil.which("gcc")


class CompilerMissing(ExoError):
    pass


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
    lib: ctypes.CDLL | None = None


def _functions(substeps: int, P: int, M: int) -> list[ca.Function]:
    return [build_plant_step(substeps), build_human_step(substeps), build_observe(),
            build_nmpc_residual(P, M), build_nmpc_target()]


def _nmpc_dims(funcs: list[ca.Function], P: int, M: int) -> str:
    rj, tg = funcs[3], funcs[4]
    dims = [f"#define EXO_NZ {3 * M}", f"#define EXO_NR {6 * P + 3 * M}"]
    for tag, f in (("RJ", rj), ("TG", tg)):
        dims += [f"#define EXO_{tag}_SZ_ARG {f.sz_arg()}", f"#define EXO_{tag}_SZ_RES {f.sz_res()}",
                 f"#define EXO_{tag}_SZ_IW {f.sz_iw()}", f"#define EXO_{tag}_SZ_W {f.sz_w()}"]
    return "\n".join(dims) + "\n" + c_header(NMPC_STAT, NMPC_STEP, NMPC_OUT, constants=LINE_SEARCH)


def compile_functions(funcs: list[ca.Function], subdir: str, extra_sources: tuple[Path, ...] = (),
                      dims: str = "", root: Path | None = None, dry_run: bool = False) -> Path | None:
    """Generate C for ``funcs`` (none: hand-written sources only) plus ``extra_sources``,
    compile one shared library and cache it under ``<root>/<subdir>/<hash>/libexo.so``;
    return its path (``dry_run``: the path if cached, else None, compiling nothing).

    The hash covers the generated source, the extra sources, the compiler command and
    CasADi's version.
    """
    cc = find_compiler()
    if cc is None:
        raise CompilerMissing("no C compiler found (set CC or install gcc)")
    base = ((root or artifacts_root()) / subdir).resolve()
    # generate and hash in the system's temporary folder, so a cached library is found
    # without writing anything under the artifacts (which may be read-only)
    with tempfile.TemporaryDirectory(prefix="exo-build-") as tmp:
        tmpdir = Path(tmp)
        names = []
        if funcs:
            cg = ca.CodeGenerator("exo_generated.c", {"with_header": True})
            for f in funcs:
                cg.add(f)
            cg.generate(str(tmpdir) + os.sep)
            names = ["exo_generated.c", "exo_generated.h"]
        if dims:
            (tmpdir / "exo_dims.h").write_text(dims)
            names.append("exo_dims.h")
        for src in extra_sources:
            shutil.copy(src, tmpdir / src.name)
            names.append(src.name)
        h = hashlib.sha256()
        for name in names:
            h.update((tmpdir / name).read_bytes())
        h.update(" ".join([cc, *CFLAGS, ca.__version__]).encode())
        key = h.hexdigest()[:16]
        final = base / key
        lib = final / "libexo.so"
        if lib.is_file():
            return lib
        if dry_run:
            return None
        try:
            base.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ExoError(f"{base}: cannot create the kernel cache "
                           f"({exc.strerror or type(exc).__name__})") from None
        c_files = [n for n in names if n.endswith(".c")]
        cmd = [cc, *CFLAGS, "-o", str(tmpdir / "libexo.so"), *c_files, "-lm"]
        proc = subprocess.run(cmd, cwd=tmpdir, capture_output=True, text=True)
        if proc.returncode != 0:
            raise ExoError(f"compiling {subdir} failed: {proc.stderr.strip()[:500]}")
        staged = base / f".staged-{key}-{os.getpid()}"
        try:
            shutil.copytree(tmpdir, staged)
        except OSError as exc:
            raise ExoError(f"{base}: cannot write the kernel cache "
                           f"({exc.strerror or type(exc).__name__})") from None
        try:
            os.rename(staged, final)
        except OSError:  # another process finished first: theirs is identical
            shutil.rmtree(staged, ignore_errors=True)
        return lib


def library_cached(substeps: int, P: int, M: int, root: Path | None = None) -> bool:
    """Whether the loop's library for this structure is already compiled (the check
    generates the source to hash it, ~1 s, and writes nothing)."""
    if find_compiler() is None:
        return True  # nothing to compile: the interpreted kernels load at once
    funcs = _functions(substeps, P, M)
    return compile_functions(funcs, "kernels", (CSRC / "gnsqp.c",), _nmpc_dims(funcs, P, M),
                             root, dry_run=True) is not None


def build_library(substeps: int, P: int, M: int, root: Path | None = None) -> Path:
    """Generate, compile and cache the loop's shared library; return its path."""
    funcs = _functions(substeps, P, M)
    return compile_functions(funcs, "kernels", (CSRC / "gnsqp.c",), _nmpc_dims(funcs, P, M), root)


@lru_cache(maxsize=8)
def load_kernels(substeps: int, P: int, M: int, mode: str = "auto") -> Kernels:
    """The loop's functions for this structure; ``mode`` is ``auto|compiled|interpreted``."""
    funcs = _functions(substeps, P, M)
    lib = None
    if mode in ("auto", "compiled"):
        try:
            path = build_library(substeps, P, M)
            lib = ctypes.CDLL(str(path.resolve()))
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
    return Kernels("compiled", substeps, P, M, *calls, lib=lib)
