/*
 * The learned controllers in plain C: a dense tanh MLP and the Hybrid NMPC-DNN-PI step.
 *
 * sizes[0..n_layers] are the widths (input, hidden..., output); params holds, layer after
 * layer, W (row-major, out x in) then b.  Hidden layers use tanh, the last is linear.
 * Input/output scalers are folded into the first and last layers by the caller.
 * work needs 2 * max(sizes) doubles.  Weights stay in arrays (generated straight-line
 * code with every weight as a literal was slower); measured here, 12-50-50-50-3 takes
 * about 3 µs, two thirds of it in the 150 exp calls.
 */
#include <math.h>
#include "exo_dims.h" /* EXO_OBS_*, EXO_PAR_*, EXO_HYB_*: offsets from exo/layout.py */

int exo_mlp_eval(const int *sizes, int n_layers, const double *params, const double *x,
                 double *y, double *work) {
    int widest = 0;
    for (int l = 0; l <= n_layers; ++l) if (sizes[l] > widest) widest = sizes[l];
    const double *in = x;
    double *bufs[2] = {work, work + widest};
    const double *p = params;
    for (int l = 0; l < n_layers; ++l) {
        int n_in = sizes[l], n_out = sizes[l + 1];
        double *out = (l == n_layers - 1) ? y : bufs[l & 1];
        const double *W = p, *b = p + n_in * n_out;
        for (int i = 0; i < n_out; ++i) {
            /* four partial sums: breaks the add-latency chain of one long dot product */
            const double *row = W + i * n_in;
            double a0 = 0.0, a1 = 0.0, a2 = 0.0, a3 = 0.0;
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
        if (l < n_layers - 1) {
            /* tanh(v) = (e^2v − 1) / (e^2v + 1), cheaper than libm's tanh; |v| ≤ 20 loses
             * nothing since tanh(20) = 1 in double precision */
            for (int i = 0; i < n_out; ++i) {
                double e = exp(2.0 * fmin(fmax(out[i], -20.0), 20.0));
                out[i] = (e - 1.0) / (e + 1.0);
            }
        }
        p = b + n_out;
        in = out;
    }
    return 0;
}

/*
 * One step of Eq. 10: T = O + K_P e + K_I s,  s <- s + e,  e = (T_int - T_intd) / r,
 * with T_int, T_intd where the observation layout puts them (EXO_OBS_TINT, _TINTD).
 * par = (K_P, K_I, I_lim, U_lim, anti_windup, r1, r2, r3) as EXO_PAR_*; limits may be
 * INFINITY.  With anti_windup, s holds while the output saturates in the direction e
 * pushes, and |K_I s| <= I_lim.  Last, the move bound |T - prev| <= EXO_PAR_RATE_LIMIT.
 * s and prev (the last output) are updated in place; out = (T, O, P, I) as EXO_HYB_*.
 */
static double move_bound(double T, double *prev, double rate) {
    if (T > *prev + rate) T = *prev + rate;
    if (T < *prev - rate) T = *prev - rate;
    *prev = T;
    return T;
}

/* The network alone with the move bound |y - prev| <= rate (INFINITY: none). */
int exo_mlp_limited(const int *sizes, int n_layers, const double *params, const double *x,
                    double *y, double *work, double rate, double *prev) {
    exo_mlp_eval(sizes, n_layers, params, x, y, work);
    for (int j = 0; j < 3; ++j) y[j] = move_bound(y[j], prev + j, rate);
    return 0;
}

int exo_hybrid_step(const int *sizes, int n_layers, const double *params, const double *x,
                    const double *par, double *s, double *prev, double *out, double *work) {
    double O[3];
    exo_mlp_eval(sizes, n_layers, params, x, O, work);
    const double kp = par[EXO_PAR_KP], ki = par[EXO_PAR_KI];
    const double ilim = par[EXO_PAR_INTEGRAL_LIMIT], ulim = par[EXO_PAR_OUTPUT_LIMIT];
    const int aw = par[EXO_PAR_ANTI_WINDUP] > 0.0;
    for (int j = 0; j < 3; ++j) {
        double e = (x[EXO_OBS_TINT + j] - x[EXO_OBS_TINTD + j]) / par[EXO_PAR_LEVER + j];
        double s_try = s[j] + e;
        double unsat = O[j] + kp * e + ki * s_try;
        double s_new = (aw && fabs(unsat) > ulim && e * unsat > 0.0) ? s[j] : s_try;
        if (ki > 0.0) {
            double bound = ilim / ki;
            if (s_new > bound) s_new = bound;
            if (s_new < -bound) s_new = -bound;
        }
        s[j] = s_new;
        double T = O[j] + kp * e + ki * s_new;
        if (T > ulim) T = ulim;
        if (T < -ulim) T = -ulim;
        out[EXO_HYB_T_R + j] = move_bound(T, prev + j, par[EXO_PAR_RATE_LIMIT]);
        out[EXO_HYB_O + j] = O[j];
        out[EXO_HYB_P + j] = kp * e;
        out[EXO_HYB_I + j] = ki * s_new;
    }
    return 0;
}

/*
 * The runtime guard (issue 9): 1 when the network input x (n values) is outside the
 * training envelope, else 0; a non-finite input is always outside.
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
