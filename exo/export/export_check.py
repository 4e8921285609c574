"""Proof that an export is the controller that was evaluated: compile it, replay the
observations ``exo evaluate`` recorded on the unseen case through it, time its step."""

from __future__ import annotations

import ctypes
import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from exo.config.names import INPUT_SETS
from exo.core.errors import ExoError
from exo.export.c_export import STATE_WORDS
from exo.native.cbuild import find_compiler
from exo.net.network import input_matrix
from exo.sim.h5io import read_group

CFLAGS = ["-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]
"""The export compiles warning-free, strictly C99, with these."""


def compile_shared(folder: Path, out: Path) -> None:
    cc = find_compiler()
    cmd = [cc, *CFLAGS, "-fPIC", "-shared", "-o", str(out), str(folder / "exo_hybrid.c"), "-lm"]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise ExoError(f"{folder / 'exo_hybrid.c'}: does not compile: {p.stderr.strip()[:300]}")


BENCH_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <time.h>
#include "exo_hybrid.h"
int main(void) {
    exo_hybrid_state s; exo_real x[EXO_N_IN], t[3]; exo_real acc = 0;
    for (int i = 0; i < EXO_N_IN; ++i) x[i] = (exo_real)(0.5 * (EXO_X_MIN[i] + EXO_X_MAX[i]));
    exo_hybrid_init(&s);
    const int n = 200000;
    struct timespec a, b;
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (int k = 0; k < n; ++k) { x[0] += (exo_real)1e-9; exo_hybrid_step(&s, x, t); acc += t[0]; }
    clock_gettime(CLOCK_MONOTONIC, &b);
    double ns = ((b.tv_sec - a.tv_sec) * 1e9 + (b.tv_nsec - a.tv_nsec)) / n;
    printf("%.3f %g\n", ns, (double)acc);
    return 0;
}
"""


def time_step(folder: Path) -> float:
    """Nanoseconds per ``exo_hybrid_step`` call, in a C loop compiled with the export."""
    cc = find_compiler()
    with tempfile.TemporaryDirectory() as tmp:
        src, exe = Path(tmp) / "bench.c", Path(tmp) / "bench"
        src.write_text(BENCH_C)
        p = subprocess.run([cc, "-O2", "-std=c99", f"-I{folder}", "-o", str(exe), str(src),
                            str(folder / "exo_hybrid.c"), "-lm"], capture_output=True, text=True)
        if p.returncode != 0:
            raise ExoError(f"timing harness does not compile: {p.stderr.strip()[:300]}")
        runs = [float(subprocess.run([str(exe)], capture_output=True, text=True,
                                     check=True).stdout.split()[0]) for _ in range(3)]
    return min(runs)


def recorded_inputs(results: Path, name: str, fields: tuple[str, ...], dtype) -> tuple:
    """The network inputs ``exo evaluate`` recorded for controller ``name`` on the unseen
    case (T_R(k−1) rebuilt from T_R), and the group with what the controller output."""
    g = read_group(results, f"unseen/{name}")
    n = len(g["t"])
    case = json.loads((Path(results).parent / "metrics.json").read_text())["case"]
    src = {"theta_r": g["theta_r"], "dtheta_r": g["dtheta_r"], "T_int": g["T_int"],
           "T_intd": g["T_intd"], "T_R_prev": np.vstack([np.zeros((1, 3)), g["T_R"][:-1]]),
           "body": np.tile([case["mass"], case["height"]], (n, 1)),
           "control_step": np.full(n, case["control_step"])}
    return input_matrix(fields, src, n, dtype), g


def move_bounded(y: np.ndarray, rate: float | None) -> np.ndarray:
    """The network's outputs ``y`` (one row per step) through the move bound ``|T_R(k) −
    T_R(k−1)| ≤ rate`` from ``T_R(−1) = 0``, as the evaluated NMPC-DNN applies it
    (``exo_move_bound`` in policy.c: the same two comparisons, so the same doubles); the
    export's ``exo_dnn_step`` is the network alone and leaves the bound to the caller."""
    if rate is None or not np.isfinite(rate):
        return y
    out = np.empty_like(y)
    prev = np.zeros(y.shape[1], y.dtype)
    for k in range(len(y)):
        t = np.minimum(y[k], prev + rate)
        prev = out[k] = np.maximum(t, prev - rate)
    return out


def replay(folder: Path, results: Path, precision: str, input_set: str,
           rate: float | None = None) -> dict:
    """Feed the exported C the observations ``exo evaluate`` recorded on the unseen case;
    max |ΔT_R| against the evaluated hybrid and NMPC-DNN, step by step (the network alone
    through the move bound ``rate``, ``hybrid.rate_limit``, as it was evaluated)."""
    ct = ctypes.c_float if precision == "float32" else ctypes.c_double
    dt = np.float32 if precision == "float32" else np.float64
    fields = INPUT_SETS[input_set]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        lib_path = Path(tmp) / "libexo_export.so"
        compile_shared(folder, lib_path)
        lib = ctypes.CDLL(str(lib_path))
        state = (ct * STATE_WORDS)()
        y = np.zeros(3, dt)
        for name, fn in (("hybrid", lib.exo_hybrid_step), ("nmpc-dnn", lib.exo_dnn_step)):
            X, g = recorded_inputs(results, name, fields, dt)
            lib.exo_hybrid_init(state)
            got = np.zeros((len(X), 3))
            yp = y.ctypes.data_as(ctypes.c_void_p)
            for k in range(len(X)):
                xp = X[k].ctypes.data_as(ctypes.c_void_p)
                if name == "hybrid":
                    fn(state, xp, yp)
                else:
                    fn(xp, yp)
                got[k] = y
            if name == "nmpc-dnn":
                got = move_bounded(got, rate)
            out[name] = {"steps": len(X),
                         "max_abs_diff_Nm": float(np.max(np.abs(got - g["T_R"])))}
    return out
