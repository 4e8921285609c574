"""``exo export``: the trained controller as dependency-free C99, proven equal to the one
evaluated.

Layout under ``<artifacts>/export/<key>/`` (``key`` covers the model's files, the
``hybrid`` and ``straps`` sections, the precision and the package version)::

    exo_hybrid.h    the API, every input (name, unit, order), the gains, the lever arms,
                    the training envelope (per-input min/max) and the model hash
    exo_hybrid.c    the network with its scalers folded in as ``static const`` arrays and
                    Eq. 10's PI law with the config's anti-windup and saturation, the code
                    being the shared part of ``exo/csrc/policy.c`` (the evaluated one) in
                    the export's precision; needs only <math.h>; no allocation, no global
                    mutable state (the integral lives in a caller-owned
                    ``exo_hybrid_state``)
    example.c       a ten-line program that runs one step
    manifest.json   flash bytes (weights), RAM bytes (state + scratch), multiply-adds per
                    step, and, after ``--verify``, the replay figures

``verify`` compiles the export with the system compiler, replays the observations that
``exo evaluate`` recorded for the hybrid and NMPC-DNN on the unseen case, and compares the
exported T_R step by step with the evaluated controller's; it also times the C step in a
loop compiled with the export (ns per call).
"""

from __future__ import annotations

import ctypes
import json
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np

from exo import __version__
from exo.artifacts import check_cached, ensure_writable, publish, stage_dir
from exo.config import ExoConfig, content_hash
from exo.controllers import pi_parameters
from exo.errors import ExoError
from exo.h5io import read_group
from exo.kernels import find_compiler
from exo.layout import HYBRID_OUT, PI_PAR, c_header
from exo.network import INPUT_SETS, Scaler, column_names, input_matrix
from exo.policy import NumpyPolicy, load_policy, model_hash, shared_c_source

UNITS = {"theta_r": "rad", "dtheta_r": "rad/s", "T_int": "N·m", "T_intd": "N·m",
         "T_R_prev": "N·m", "mass": "kg", "height": "m", "control_step": "s"}
MEANING = {"theta_r": "robot joint angle", "dtheta_r": "robot joint velocity",
           "T_int": "measured interaction torque", "T_intd": "desired interaction torque",
           "T_R_prev": "previously applied robot torque", "mass": "the subject's body mass",
           "height": "the subject's height", "control_step": "the control step"}
CTYPE = {"float32": "float", "float64": "double"}
MATHS = {"float": {"EXO_EXP": "expf", "EXO_FABS": "fabsf"},
         "double": {"EXO_EXP": "exp", "EXO_FABS": "fabs"}}
"""The maths policy.c's shared part calls, in each exported precision (<math.h>, C99)."""
CFLAGS = ["-O2", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]


STATE_WORDS = 6  # exo_hybrid_state: the integral sum and the last output, 3 each


def export_key(cfg: ExoConfig, model_hash: str, precision: str, fmt: str) -> str:
    return content_hash({"model": model_hash, "hybrid": cfg.hybrid.model_dump(mode="json"),
                         "lever_arm": list(cfg.straps.lever_arm), "precision": precision,
                         "format": fmt, "version": __version__})


def _array(name: str, values: np.ndarray, ctype: str) -> str:
    body = ", ".join(_lit(float(v), ctype) for v in np.asarray(values, float).ravel())
    return f"static const exo_real {name}[{values.size}] = {{{body}}};\n"


def _lit(v: float, ctype: str) -> str:
    """A C literal that reads back to exactly ``v`` (double) or ``float32(v)`` (float)."""
    v = float(v)
    if not np.isfinite(v):
        return "INFINITY"
    return repr(v) if ctype == "double" else f"{float(np.float32(v))!r}f"


def sizes(policy: NumpyPolicy, precision: str) -> dict:
    """Flash (weights), RAM (state + scratch) and multiply-adds of one hybrid step."""
    word = 4 if precision == "float32" else 8
    n_par = sum(W.size + b.size for W, b in policy.layers)
    widest = max(W.shape[0] for W, _ in policy.layers)
    macs = sum(W.size for W, _ in policy.layers)
    return {"flash_bytes_weights": n_par * word, "parameters": n_par,
            "ram_bytes_state": STATE_WORDS * word, "ram_bytes_scratch": 2 * widest * word,
            "multiply_adds_per_step": macs}


def render(policy: NumpyPolicy, meta: dict, cfg: ExoConfig, model_hash: str,
           precision: str) -> tuple[str, str, str]:
    """``(exo_hybrid.h, exo_hybrid.c, example.c)`` for this network and PI law."""
    ct = CTYPE[precision]
    fields = INPUT_SETS[meta["input_set"]]
    columns = column_names(fields)
    n_in = len(columns)
    if len(meta["inputs"]) != n_in:
        raise ExoError(f"model.json: {len(meta['inputs'])} inputs listed but input set "
                       f"{meta['input_set']!r} has {n_in}; the model's files disagree")
    if policy.layers[0][0].shape[1] != n_in:
        raise ExoError(f"model.pt: first layer takes {policy.layers[0][0].shape[1]} inputs, "
                       f"model.json lists {n_in}; the model's files disagree")
    env = Scaler.from_json(meta["input_scaler"])
    par = pi_parameters(cfg.hybrid, tuple(cfg.straps.lever_arm))
    v = PI_PAR.views(par)
    rate = cfg.hybrid.rate_limit if cfg.hybrid.rate_limit is not None else float("inf")
    widths = [n_in] + [W.shape[0] for W, _ in policy.layers]
    def field(col: str) -> str:
        return col.split("[")[0]

    doc_inputs = "\n".join(
        f" *   x[{i:2d}]  {col}  {MEANING[field(col)]}, {UNITS[field(col)]}   "
        f"training range [{env.lo[i]:.6g}, {env.hi[i]:.6g}]" for i, col in enumerate(columns))
    s = sizes(policy, precision)
    header = f"""/*
 * exo_hybrid.h: the Hybrid NMPC-DNN-PI controller (Aliyari & Vossoughi, Eq. 10), exported
 * by exo {__version__} from model {model_hash} ({precision}).  C99, <math.h> only, no
 * allocation, no global mutable state: call exo_hybrid_init once, then exo_hybrid_step
 * every control step with the measured inputs.
 *
 * Inputs x[EXO_N_IN], in this order (joints ankle, knee, hip):
{doc_inputs}
 * Outside the training range the network extrapolates: check x against EXO_X_MIN/MAX.
 *
 * Output t_r[3]: robot joint torque T_R, N·m (ankle, knee, hip).
 *   T_R = O(x) + K_P e + K_I sum(e),  e = (T_int - T_intd) / r   (N, per joint)
 *   K_P = {v['kp'][0]:g} N·m/N, K_I = {v['ki'][0]:g} N·m/N (sum over control steps),
 *   lever arms r = {', '.join(f'{x:g}' for x in v['lever'])} m,
 *   anti-windup {'on' if v['anti_windup'][0] else 'off'} (|K_I sum| <= {v['integral_limit'][0]:g} N·m),
 *   saturation |T_R| <= {v['output_limit'][0]:g} N·m,
 *   move bound |T_R(k) - T_R(k-1)| <= {rate:g} N·m per step (inf: none).
 * Sizes: {s['flash_bytes_weights']} bytes of weights, {s['ram_bytes_state']} bytes of state,
 * {s['ram_bytes_scratch']} bytes of stack scratch, {s['multiply_adds_per_step']} multiply-adds per step.
 */
#ifndef EXO_HYBRID_H
#define EXO_HYBRID_H

#define EXO_N_IN {n_in}
#define EXO_N_OUT 3
#define EXO_MODEL_HASH "{model_hash}"

typedef {ct} exo_real;

/* The controller's memory: the running sum of e per joint (N) and the last output
 * T_R(k-1) (N·m), which the move bound is relative to. */
typedef struct {{
    exo_real s[3];
    exo_real t_prev[3];
}} exo_hybrid_state;

/* Per-input training envelope (the min/max seen in training), same order as x. */
extern const exo_real EXO_X_MIN[EXO_N_IN];
extern const exo_real EXO_X_MAX[EXO_N_IN];

void exo_hybrid_init(exo_hybrid_state *s);
/* The network alone (NMPC-DNN): o[3] = O(x), N·m. */
void exo_dnn_step(const exo_real x[EXO_N_IN], exo_real o[3]);
/* One control step of the hybrid: updates s, writes t_r[3]. */
void exo_hybrid_step(exo_hybrid_state *s, const exo_real x[EXO_N_IN], exo_real t_r[3]);

#endif
"""
    n_layers = len(policy.layers)
    weights = "".join(_array(f"W{i}", W, ct) + _array(f"B{i}", b, ct)
                      for i, (W, b) in enumerate(policy.layers))
    widest = max(widths[1:])
    calls = []
    for i in range(n_layers):  # x -> h0 -> h1 -> h0 ... -> o
        src = "x" if i == 0 else ("h0" if i % 2 == 1 else "h1")
        dst = "o" if i == n_layers - 1 else ("h0" if i % 2 == 0 else "h1")
        calls.append(f"    exo_dense({widths[i]}, {widths[i + 1]}, W{i}, B{i}, {src}, {dst}, "
                     f"{int(i < n_layers - 1)});")
    i_tint, i_tintd = 3 * fields.index("T_int"), 3 * fields.index("T_intd")
    maths = MATHS[ct]
    source = f"""/* exo_hybrid.c: see exo_hybrid.h.  Generated by `exo export`; do not edit.
 * The network and Eq. 10's step are exo's own (the shared part of its csrc/policy.c,
 * written once for both), here in exo_real = {ct}. */
#include <math.h>
#include "exo_hybrid.h"

#define EXO_SHARED static
{chr(10).join(f"#define {name} {fn}" for name, fn in maths.items())}
/* Offsets into the PI parameters and the step's output (exo/layout.py). */
{c_header(PI_PAR, HYBRID_OUT)}
/* Layer i: W{{i}} (out x in, row-major) and B{{i}}, input and output scaling folded in. */
{weights}
/* Eq. 10's parameters as EXO_PAR_* (the header's gains, limits and lever arms). */
{_array("EXO_PI_PAR", par, ct)}
const exo_real EXO_X_MIN[EXO_N_IN] = {{{', '.join(_lit(x, ct) for x in env.lo)}}};
const exo_real EXO_X_MAX[EXO_N_IN] = {{{', '.join(_lit(x, ct) for x in env.hi)}}};

{shared_c_source()}
void exo_hybrid_init(exo_hybrid_state *s) {{
    for (int j = 0; j < 3; ++j) s->s[j] = s->t_prev[j] = 0;
}}

void exo_dnn_step(const exo_real x[EXO_N_IN], exo_real o[3]) {{
    exo_real h0[{widest}], h1[{widest}];
    (void)h0; (void)h1;
{chr(10).join(calls)}
}}

void exo_hybrid_step(exo_hybrid_state *s, const exo_real x[EXO_N_IN], exo_real t_r[3]) {{
    exo_real O[3], out[EXO_HYB_SIZE];
    exo_dnn_step(x, O);
    exo_pi_step(O, x + {i_tint}, x + {i_tintd}, EXO_PI_PAR, s->s, s->t_prev, out);
    for (int j = 0; j < 3; ++j) t_r[j] = out[EXO_HYB_T_R + j];
}}
"""
    example = """/* example.c: one control step of the exported controller.
 * cc -O2 -std=c99 example.c exo_hybrid.c -lm -o example && ./example */
#include <stdio.h>
#include "exo_hybrid.h"

int main(void) {
    exo_hybrid_state s;
    exo_real x[EXO_N_IN] = {0};   /* fill from the sensors, in the header's order */
    exo_real t_r[3];
    exo_hybrid_init(&s);
    x[0] = 1.5707963f;            /* standing: shank upright */
    exo_hybrid_step(&s, x, t_r);  /* call once per control step */
    printf("T_R = %g %g %g N·m\\n", (double)t_r[0], (double)t_r[1], (double)t_r[2]);
    return 0;
}
"""
    return header, source, example


def _compile_shared(folder: Path, out: Path) -> None:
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


def replay(folder: Path, results: Path, precision: str, input_set: str) -> dict:
    """Feed the exported C the observations ``exo evaluate`` recorded on the unseen case;
    max |ΔT_R| against the evaluated hybrid and NMPC-DNN, step by step."""
    ct = ctypes.c_float if precision == "float32" else ctypes.c_double
    dt = np.float32 if precision == "float32" else np.float64
    fields = INPUT_SETS[input_set]
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        lib_path = Path(tmp) / "libexo_export.so"
        _compile_shared(folder, lib_path)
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
            out[name] = {"steps": len(X),
                         "max_abs_diff_Nm": float(np.max(np.abs(got - g["T_R"])))}
    return out


FORMATS = ("c", "onnx", "all")


def run(cfg: ExoConfig, *, model: Path, precision: str = "float32", verify: bool = False,
        results: Path | None = None, root: Path | None = None, out: Path | None = None,
        force: bool = False, fmt: str = "c") -> tuple[Path, dict]:
    """Export the model's controller; with ``verify``, replay ``results`` (evaluate's
    results.h5) through the compiled export and time it."""
    if precision not in CTYPE:
        raise ExoError(f"--precision: must be float32 or float64 (got {precision!r})")
    if fmt not in FORMATS:
        raise ExoError(f"--format: must be c, onnx or all (got {fmt!r})")
    want_c, want_onnx = fmt in ("c", "all"), fmt in ("onnx", "all")
    model = Path(model)
    policy, meta = load_policy(model, cfg)
    mh = model_hash(model)
    key = export_key(cfg, mh, precision, fmt)
    final = Path(out) if out is not None else stage_dir("export", key, root)
    if verify and want_c and find_compiler() is None:
        raise ExoError("--verify: no C compiler found (set CC or install gcc)")
    if verify and (results is None or not Path(results).is_file()):
        raise ExoError(f"--verify: no evaluate results at {results}; run `exo evaluate` first")
    found = check_cached(final)
    if found.manifest is not None and not force and (not verify or "verify" in found.manifest):
        return final, found.manifest
    if want_onnx:
        try:
            import onnx  # noqa: F401  (optional: the [export] extra; checked before any work)
        except ImportError:
            raise ExoError("--format onnx needs the onnx package: pip install 'exo[export]'") from None
    ensure_writable(final.parent)
    header, source, example = render(policy, meta, cfg, mh, precision)

    def build(tmp: Path) -> dict:
        own = {"precision": precision, "format": fmt, "model_hash": mh,
               "input_set": meta["input_set"], "inputs": meta["inputs"], **sizes(policy, precision)}
        if want_c:
            (tmp / "exo_hybrid.h").write_text(header)
            (tmp / "exo_hybrid.c").write_text(source)
            (tmp / "example.c").write_text(example)
        if want_onnx:
            own.update(export_onnx(tmp, policy, meta, cfg, precision))
        if verify:
            own["verify"] = {}
            if want_c:
                own["verify"]["replay"] = replay(tmp, Path(results), precision, meta["input_set"])
                own["verify"]["hybrid_step_ns"] = time_step(tmp)
            if want_onnx:
                own["verify"]["onnx"] = replay_onnx(tmp, Path(results), policy, meta, cfg, precision)
        return own

    return final, publish(final, "export", key, build, replaced=found.damage,
                          upstream={"model": mh}, config={"hybrid": cfg.hybrid.model_dump(mode="json")})


def manifest_json(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


ONNX_OPSET = 17


def _torch_modules(policy: NumpyPolicy, meta: dict, cfg: ExoConfig, precision: str):
    """The folded network and one hybrid step as torch modules in the export's precision
    (the graphs ONNX gets): ``net(x) -> O`` and ``step(x, s, prev) -> (T_R, s⁺, prev⁺)``.
    ``Step`` writes Eq. 10 a second time, as tensor operations (ONNX takes a graph, not
    C); the tests hold it to the exported C, which is policy.c's."""
    import torch  # optional and heavy: only the ONNX export needs it
    from torch import nn

    dt = torch.float32 if precision == "float32" else torch.float64
    fields = INPUT_SETS[meta["input_set"]]
    i_tint, i_tintd = 3 * fields.index("T_int"), 3 * fields.index("T_intd")
    par = PI_PAR.views(pi_parameters(cfg.hybrid, tuple(cfg.straps.lever_arm)))
    rate = cfg.hybrid.rate_limit if cfg.hybrid.rate_limit is not None else float("inf")
    big = 1e30  # stands for inf in the graph (ONNX Clip takes finite bounds)

    def fin(v):
        return float(v) if np.isfinite(v) else big

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            mods = []
            for i, (W, b) in enumerate(policy.layers):
                lin = nn.Linear(W.shape[1], W.shape[0]).to(dt)
                with torch.no_grad():
                    lin.weight.copy_(torch.as_tensor(W, dtype=dt))
                    lin.bias.copy_(torch.as_tensor(b, dtype=dt))
                mods.append(lin)
                if i < len(policy.layers) - 1:
                    mods.append(nn.Tanh())
            self.f = nn.Sequential(*mods)

        def forward(self, x):
            return self.f(x)

    class Step(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = Net()
            self.register_buffer("lever", torch.as_tensor(par["lever"], dtype=dt))
            self.kp, self.ki = float(par["kp"][0]), float(par["ki"][0])
            self.ilim, self.ulim = fin(par["integral_limit"][0]), fin(par["output_limit"][0])
            self.aw, self.rate = bool(par["anti_windup"][0]), fin(rate)

        def forward(self, x, s, prev):
            O = self.net(x)
            e = (x[:, i_tint:i_tint + 3] - x[:, i_tintd:i_tintd + 3]) / self.lever
            s_try = s + e
            s_new = s_try
            if self.aw:
                unsat = O + self.kp * e + self.ki * s_try
                pushing = (torch.abs(unsat) > self.ulim) & (e * unsat > 0)
                s_new = torch.where(pushing, s, s_try)
            if self.ki > 0:
                bound = self.ilim / self.ki
                s_new = torch.clamp(s_new, -bound, bound)
            T = torch.clamp(O + self.kp * e + self.ki * s_new, -self.ulim, self.ulim)
            T = torch.minimum(torch.maximum(T, prev - self.rate), prev + self.rate)
            return T, s_new, T

    return Net().eval(), Step().eval(), dt


def export_onnx(folder: Path, policy: NumpyPolicy, meta: dict, cfg: ExoConfig,
                precision: str) -> dict:
    """``policy.onnx`` (x → O, scaling folded in) and ``hybrid_step.onnx`` (x, s, prev →
    T_R, s⁺, prev⁺: ONNX is stateless, so the integral and the last output are explicit
    inputs and outputs), both checked by ``onnx.checker``."""
    try:  # optional and heavy: the [export] extra
        import onnx
        import torch
    except ImportError:
        raise ExoError("--format onnx needs the onnx package: pip install 'exo[export]'") from None
    net, step, dt = _torch_modules(policy, meta, cfg, precision)
    n_in = len(meta["inputs"])
    x = torch.zeros(1, n_in, dtype=dt)
    z = torch.zeros(1, 3, dtype=dt)
    batch = {"x": {0: "batch"}, "s": {0: "batch"}, "prev": {0: "batch"}}
    # the TorchScript exporter is deprecated in favour of torch.export, which needs
    # onnxscript; these graphs are plain MLP + elementwise ops, which it handles exactly
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(net, (x,), str(folder / "policy.onnx"), dynamo=False,
                          opset_version=ONNX_OPSET, input_names=["x"], output_names=["O"],
                          dynamic_axes={"x": {0: "batch"}, "O": {0: "batch"}})
        torch.onnx.export(step, (x, z, z), str(folder / "hybrid_step.onnx"), dynamo=False,
                          opset_version=ONNX_OPSET, input_names=["x", "s", "prev"],
                          output_names=["T_R", "s_next", "prev_next"], dynamic_axes=batch)
    for name in ("policy.onnx", "hybrid_step.onnx"):
        onnx.checker.check_model(onnx.load(str(folder / name)))
    return {"onnx_opset": ONNX_OPSET, "onnx_files": ["policy.onnx", "hybrid_step.onnx"]}


def replay_onnx(folder: Path, results: Path, policy: NumpyPolicy, meta: dict, cfg: ExoConfig,
                precision: str) -> dict:
    """The recorded unseen case through onnxruntime: max |ΔT_R| against torch (the same
    graph in the same precision) and against the evaluated controller."""
    try:  # optional and heavy: the [export] extra
        import onnxruntime as ort
        import torch
    except ImportError:
        raise ExoError("--verify of the ONNX export needs onnxruntime: pip install 'exo[export]'") from None
    net, step, dt = _torch_modules(policy, meta, cfg, precision)
    npdt = np.float32 if precision == "float32" else np.float64
    fields = INPUT_SETS[meta["input_set"]]
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    out = {}
    for name, graph in (("nmpc-dnn", "policy.onnx"), ("hybrid", "hybrid_step.onnx")):
        sess = ort.InferenceSession(str(folder / graph), opts, providers=["CPUExecutionProvider"])
        X, g = recorded_inputs(results, name, fields, npdt)
        if name == "nmpc-dnn":
            got = sess.run(["O"], {"x": X})[0]
            with torch.no_grad():
                ref = net(torch.as_tensor(X)).numpy()
        else:
            s, p = np.zeros((1, 3), npdt), np.zeros((1, 3), npdt)
            ts, tp = torch.zeros(1, 3, dtype=dt), torch.zeros(1, 3, dtype=dt)
            got, ref = np.zeros((len(X), 3)), np.zeros((len(X), 3))
            with torch.no_grad():
                for k in range(len(X)):
                    T, s, p = sess.run(None, {"x": X[k:k + 1], "s": s, "prev": p})
                    got[k] = T[0]
                    Tt, ts, tp = step(torch.as_tensor(X[k:k + 1]), ts, tp)
                    ref[k] = Tt.numpy()[0]
        out[name] = {"steps": len(X), "max_abs_diff_vs_torch_Nm": float(np.max(np.abs(got - ref))),
                     "max_abs_diff_vs_evaluated_Nm": float(np.max(np.abs(got - g["T_R"])))}
    return out
