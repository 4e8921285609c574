"""The trained controller as dependency-free C99: the text of ``exo export``'s files.

``exo_hybrid.c`` is the shared part of ``exo/native/csrc/policy.c`` (the network layer, the move
bound and Eq. 10's PI step, the code the evaluated controllers run) in the export's
precision, plus the network's weights with the scalers folded in, the PI parameters and the
training envelope as ``static const`` arrays; ``exo_hybrid.h`` documents every input (name,
unit, order, training range), the gains and the sizes.
"""

from __future__ import annotations

import numpy as np

from exo import __version__
from exo.config.names import INPUT_SETS
from exo.core.errors import ExoError
from exo.hybrid.pi import pi_parameters
from exo.native.layout import HYBRID_OUT, PI_PAR, c_header
from exo.net.network import Scaler, column_names
from exo.net.policy import NumpyPolicy, shared_c_source
from exo.pipeline.load import ExoConfig

UNITS = {"theta_r": "rad", "dtheta_r": "rad/s", "T_int": "N·m", "T_intd": "N·m",
         "T_R_prev": "N·m", "mass": "kg", "height": "m", "control_step": "s"}
MEANING = {"theta_r": "robot joint angle", "dtheta_r": "robot joint velocity",
           "T_int": "measured interaction torque", "T_intd": "desired interaction torque",
           "T_R_prev": "previously applied robot torque", "mass": "the subject's body mass",
           "height": "the subject's height", "control_step": "the control step"}
CTYPE = {"float32": "float", "float64": "double"}
MATHS = {"float": {"EXO_EXP": "expf", "EXO_FABS": "fabsf", "EXO_TANH": "exo_tanh_rational"},
         "double": {"EXO_EXP": "exp", "EXO_FABS": "fabs", "EXO_TANH": "exo_tanh_exp"}}
"""The maths policy.c's shared part calls, in each exported precision (<math.h>, C99)."""


STATE_WORDS = 6  # exo_hybrid_state: the integral sum and the last output, 3 each


def precision_macro(precision: str) -> str:
    """The header's precision mark, ``EXO_PRECISION_FLOAT32`` or ``EXO_PRECISION_FLOAT64``,
    which the source checks at compile time."""
    return f"EXO_PRECISION_{precision.upper()}"


def c_array(name: str, values: np.ndarray, ctype: str) -> str:
    """``static const exo_real name[n] = {...};`` with every value exactly representable."""
    body = ", ".join(c_literal(float(v), ctype) for v in np.asarray(values, float).ravel())
    return f"static const exo_real {name}[{values.size}] = {{{body}}};\n"


def c_literal(v: float, ctype: str) -> str:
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
           precision: str, warnings: tuple[str, ...] | list[str] = ()) -> tuple[str, str, str]:
    """``(exo_hybrid.h, exo_hybrid.c, example.c)`` for this network and PI law; each of
    ``warnings`` (the model trained for another plant) is a line of the header's comment."""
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
    # the training inputs' own min/max (after DAgger wider than the warm-started scalers);
    # a model from before the envelope was recorded falls back to its scaler's range
    sx = Scaler.from_json(meta["input_scaler"])
    rec = meta.get("input_envelope") or {}
    env = Scaler(np.asarray(rec.get("lo", sx.lo), float), np.asarray(rec.get("hi", sx.hi), float))
    par = pi_parameters(cfg.hybrid, tuple(cfg.straps.lever_arm), cfg.evaluation.control_step)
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
 *{"".join(chr(10) + " * WARNING: " + w.replace("*/", "* /") for w in warnings)}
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
/* The precision this header was exported in: exo_hybrid.c refuses to compile with a header
 * of another one (a float header with a double source would link and compute garbage). */
#define {precision_macro(precision)} 1

typedef {ct} exo_real;

#ifdef __cplusplus
extern "C" {{
#endif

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

#ifdef __cplusplus
}}
#endif

#endif
"""
    n_layers = len(policy.layers)
    weights = "".join(c_array(f"W{i}", W, ct) + c_array(f"B{i}", b, ct)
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

#ifndef {precision_macro(precision)}
#error "exo_hybrid.h is of another precision than this {precision} exo_hybrid.c: use its own header"
#endif

#define EXO_SHARED static
{chr(10).join(f"#define {name} {fn}" for name, fn in maths.items())}
/* Offsets into the PI parameters and the step's output (exo/native/layout.py). */
{c_header(PI_PAR, HYBRID_OUT)}
/* Layer i: W{{i}} (out x in, row-major) and B{{i}}, input and output scaling folded in. */
{weights}
/* Eq. 10's parameters as EXO_PAR_* (the header's gains, limits and lever arms). */
{c_array("EXO_PI_PAR", par, ct)}
const exo_real EXO_X_MIN[EXO_N_IN] = {{{', '.join(c_literal(x, ct) for x in env.lo)}}};
const exo_real EXO_X_MAX[EXO_N_IN] = {{{', '.join(c_literal(x, ct) for x in env.hi)}}};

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
