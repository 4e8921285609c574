/*
 * The learned controllers in plain C: a dense tanh MLP, Eq. 10's PI step on any base
 * torque, the Hybrid NMPC-DNN-PI step that joins them, and the runtime guard.
 *
 * The part between the "exo:shared" markers is also the body of the exported controller:
 * `exo export` (exo/export/c_export.py, through exo.net.policy.shared_c_source) copies it into exo_hybrid.c, so the network's layer and
 * Eq. 10 are written once (the export chains its layers in straight-line calls, which the
 * compiler specialises to each layer's sizes).  That part is written in exo_real (double
 * here, the export's precision there), with integer literals (exact in either type), the
 * maths through EXO_EXP, EXO_FABS and EXO_TANH, and its entry point declared EXO_SHARED
 * (exported from this library, static in the export).
 */
#include <math.h>
#include "exo_dims.h" /* EXO_OBS_*, EXO_PAR_*, EXO_HYB_*: offsets from exo/native/layout.py */

typedef double exo_real;
#define EXO_SHARED
#define EXO_EXP exp
#define EXO_FABS fabs
#define EXO_TANH exo_tanh_exp

/* exo:shared begin */
/*
 * tanh(v) = (e^2v − 1) / (e^2v + 1), cheaper than libm's tanh; |v| ≤ 20 loses nothing
 * since tanh(20) = 1 in double precision, and keeps e^2v finite.  The clamp is
 * fmin(fmax(v, -20), 20) (NaN to -20 included) without the libm calls.  This library's
 * tanh and the float64 export's (EXO_TANH).
 */
static inline exo_real exo_tanh_exp(exo_real v) {
    if (!(v >= -20)) v = -20;
    if (v > 20) v = 20;
    exo_real e = EXO_EXP(2 * v);
    return (e - 1) / (e + 1);
}

/*
 * The float32 export's tanh (EXO_TANH there): v P(v²) / Q(v²), degrees 4 and 4 in v²,
 * fitted for relative error on [0, 9] (1.25e-7 in exact arithmetic; every coefficient
 * positive, so Q has no pole), clamped to ±1, which it is beyond ±9 (tanh 9 = 1 − 3e-8).  No exp: the hidden
 * layers' 150 calls were two thirds of a float32 step.  Measured against the float64
 * tanh when evaluated in float: tests/test_export.py.
 */
static inline float exo_tanh_rational(float v) {
    if (!(v >= -9.0f)) v = -9.0f; /* NaN to -1, as the exp form's clamp does */
    if (v > 9.0f) v = 9.0f;
    const float x2 = v * v;
    const float p = 0.99999999826644640f + x2 * (0.13417187187060153f + x2 * (3.5383870750556193e-3f
                    + x2 * (2.130695341509732e-5f + x2 * 1.430894105980407e-8f)));
    const float q = 1.0f + x2 * (0.4675051591408669f + x2 * (2.6040197185070803e-2f
                    + x2 * (3.355355938601749e-4f + x2 * 8.16984978817964e-7f)));
    const float t = v * p / q;
    return t > 1.0f ? 1.0f : (t < -1.0f ? -1.0f : t); /* never past ±1 */
}

/*
 * One layer of the network: out = W in + b (W row-major, n_out x n_in), then tanh when
 * hidden.  Input/output scalers are folded into the first and last layers by the caller.
 * Weights stay in arrays (generated straight-line code with every weight as a literal was
 * slower); measured here, 12-50-50-50-3 takes about 3 µs in double, two thirds of it in
 * the 150 exp calls (the float32 export's tanh has none: exo_tanh_rational).
 */
static inline void exo_dense(int n_in, int n_out, const exo_real *W, const exo_real *b,
                             const exo_real *in, exo_real *out, int hidden) {
    for (int i = 0; i < n_out; ++i) {
        /* four partial sums: breaks the add-latency chain of one long dot product */
        const exo_real *row = W + i * n_in;
        exo_real a0 = 0, a1 = 0, a2 = 0, a3 = 0;
        int j = 0;
        for (; j + 4 <= n_in; j += 4) {
            a0 += row[j] * in[j];
            a1 += row[j + 1] * in[j + 1];
            a2 += row[j + 2] * in[j + 2];
            a3 += row[j + 3] * in[j + 3];
        }
        for (; j < n_in; ++j) a0 += row[j] * in[j];
        out[i] = b[i] + ((a0 + a1) + (a2 + a3));
    }
    if (hidden)
        for (int i = 0; i < n_out; ++i) out[i] = EXO_TANH(out[i]);
}

/* The move bound |T - prev| <= rate (INFINITY: none); prev becomes the result. */
static exo_real exo_move_bound(exo_real T, exo_real *prev, exo_real rate) {
    if (T > *prev + rate) T = *prev + rate;
    if (T < *prev - rate) T = *prev - rate;
    *prev = T;
    return T;
}

/*
 * One step of Eq. 10 on a base torque O (the network's, the NMPC's, or zero), per joint:
 *   T = O + K_P e + K_I s,  s <- s + e,  e = (T_int - T_intd) / r.
 * par = (K_P, K_I, I_lim, U_lim, anti_windup, r1, r2, r3, rate) as EXO_PAR_*; limits may
 * be INFINITY.  With anti_windup, s holds while the output saturates in the direction e
 * pushes, and |K_I s| <= I_lim; then |T| <= U_lim.  With prev (the last output, updated)
 * the move bound |T - prev| <= rate follows; prev NULL: none (the caller bounds it).
 * s is updated in place; out = (T, O, P, I) as EXO_HYB_* (out must not alias the inputs).
 * The operations are those of the CasADi reference, exo.hybrid.pi.pi_law, in its order.
 */
EXO_SHARED int exo_pi_step(const exo_real *O, const exo_real *tint, const exo_real *tintd,
                           const exo_real *par, exo_real *s, exo_real *prev, exo_real *out) {
    const exo_real kp = par[EXO_PAR_KP], ki = par[EXO_PAR_KI];
    const exo_real ilim = par[EXO_PAR_INTEGRAL_LIMIT], ulim = par[EXO_PAR_OUTPUT_LIMIT];
    const int aw = par[EXO_PAR_ANTI_WINDUP] > 0;
    for (int j = 0; j < 3; ++j) {
        exo_real e = (tint[j] - tintd[j]) / par[EXO_PAR_LEVER + j];
        exo_real s_try = s[j] + e;
        exo_real unsat = O[j] + kp * e + ki * s_try;
        exo_real s_new = (aw && EXO_FABS(unsat) > ulim && e * unsat > 0) ? s[j] : s_try;
        if (ki > 0) {
            exo_real bound = ilim / ki;
            if (s_new > bound) s_new = bound;
            if (s_new < -bound) s_new = -bound;
        }
        s[j] = s_new;
        exo_real T = O[j] + kp * e + ki * s_new;
        if (T > ulim) T = ulim;
        if (T < -ulim) T = -ulim;
        out[EXO_HYB_T_R + j] = prev ? exo_move_bound(T, prev + j, par[EXO_PAR_RATE_LIMIT]) : T;
        out[EXO_HYB_O + j] = O[j];
        out[EXO_HYB_P + j] = kp * e;
        out[EXO_HYB_I + j] = ki * s_new;
    }
    return 0;
}
/* exo:shared end */

/*
 * The network: sizes[0..n_layers] are the widths (input, hidden..., output); params holds,
 * layer after layer, W (row-major, out x in) then b.  Hidden layers use tanh, the last is
 * linear.  work needs 2 * max(sizes[1..n_layers]) doubles.
 */
int exo_mlp_eval(const int *sizes, int n_layers, const double *params, const double *x,
                 double *y, double *work) {
    int widest = 0;
    for (int l = 1; l <= n_layers; ++l) if (sizes[l] > widest) widest = sizes[l];
    const double *in = x;
    double *bufs[2] = {work, work + widest};
    const double *p = params;
    for (int l = 0; l < n_layers; ++l) {
        int n_in = sizes[l], n_out = sizes[l + 1];
        double *out = (l == n_layers - 1) ? y : bufs[l & 1];
        exo_dense(n_in, n_out, p, p + n_in * n_out, in, out, l < n_layers - 1);
        p += n_in * n_out + n_out;
        in = out;
    }
    return 0;
}

/* The network alone with the move bound |y - prev| <= rate (INFINITY: none). */
int exo_mlp_limited(const int *sizes, int n_layers, const double *params, const double *x,
                    double *y, double *work, double rate, double *prev) {
    exo_mlp_eval(sizes, n_layers, params, x, y, work);
    for (int j = 0; j < 3; ++j) y[j] = exo_move_bound(y[j], prev + j, rate);
    return 0;
}

/* The hybrid: Eq. 10 with the move bound on the network's output O(x), T_int and T_intd
 * taken from x where the observation layout puts them (EXO_OBS_TINT, _TINTD). */
int exo_hybrid_step(const int *sizes, int n_layers, const double *params, const double *x,
                    const double *par, double *s, double *prev, double *out, double *work) {
    double O[3];
    exo_mlp_eval(sizes, n_layers, params, x, O, work);
    return exo_pi_step(O, x + EXO_OBS_TINT, x + EXO_OBS_TINTD, par, s, prev, out);
}

/*
 * The runtime guard: 1 when the network input x (n values) is outside the training
 * envelope, else 0; a non-finite input is always outside.
 *   kind 0 (range):       p = lo[n], hi[n] in raw units (margins included); outside when
 *                         some x[i] is not within [lo[i], hi[i]].
 *   kind 1 (Mahalanobis): p = a[n], b[n], mean[n], W[n*n] (row-major); outside when
 *                         |W (a x + b - mean)|^2 > limit (a x + b: the input scaler).
 */
int exo_guard(int kind, int n, const double *x, const double *p, double limit) {
    if (kind == 0) {
        for (int i = 0; i < n; ++i)
            if (!(x[i] >= p[i] && x[i] <= p[n + i])) return 1;
        return 0;
    }
    double z[64];
    if (n > 64) return 1;
    for (int i = 0; i < n; ++i) z[i] = p[i] * x[i] + p[n + i] - p[2 * n + i];
    const double *W = p + 3 * n;
    double d2 = 0.0;
    for (int r = 0; r < n; ++r) {
        double acc = 0.0;
        for (int c = 0; c < n; ++c) acc += W[r * n + c] * z[c];
        d2 += acc * acc;
    }
    return !(d2 <= limit);
}
