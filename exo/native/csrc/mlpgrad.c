/*
 * The training pass of a dense tanh MLP in one sweep (dnn.kernel: fused): forward, the
 * squared error and the backward pass over blocks of EXO_RB rows, all layers per block
 * while the block's activations sit in the cache, in float32 like torch's training.
 *
 * Activations are stored feature-major inside a block (a[i * EXO_RB + r]), so every inner
 * loop runs over the block's rows: a broadcast weight times a contiguous row, which the
 * compiler vectorises without reassociating a sum.  The weight gradients, a sum over rows,
 * are summed in eight fixed partial sums per block and added to double accumulators
 * block after block: a call's result depends on nothing but its inputs (no threads in
 * here; the caller splits rows over threads and adds their results in a fixed order).
 *
 * The tanh is computed eight at a time from its own exp (2^k times a degree-7 polynomial
 * on |t| <= ln2/2, as expm1 so small arguments keep their relative accuracy): absolute
 * error below 2e-7 (tests/test_fused_train.py checks it against the float64 tanh), no
 * libm call in the loops.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define EXO_RB 96     /* rows per block: 96 floats = 12 AVX vectors per feature */
#define EXO_MAXW 512  /* the widest layer a block's buffers hold */

/* eight floats in one vector register (GCC's and Clang's vector extension: AVX's width,
 * two SSE registers without it); loads and stores through memcpy, so no alignment is
 * assumed */
typedef float v8 __attribute__((vector_size(32)));
static inline v8 ld(const float *p) { v8 v; memcpy(&v, p, sizeof v); return v; }
static inline void st(float *p, v8 v) { memcpy(p, &v, sizeof v); }
static inline v8 bc(float x) { return (v8){x, x, x, x, x, x, x, x}; }
static inline double hsum(v8 v) {
    double s = 0.0;
    for (int k = 0; k < 8; ++k) s += v[k];
    return s;
}

typedef int32_t v8i __attribute__((vector_size(32)));
static inline v8 vsel(v8i m, v8 a, v8 b) { return (v8)((m & (v8i)a) | (~m & (v8i)b)); }

/* tanh(x) = m / (m + 2), m = e^(2x) - 1, eight at a time; a NaN stays NaN */
static inline v8 vtanh(v8 x) {
    const v8 hi = bc(9.0f), lo = bc(-9.0f), shifter = bc(12582912.0f); /* 1.5 * 2^23 */
    x = vsel(x > hi, hi, x); /* tanh(9) = 1 - 3e-8 */
    x = vsel(x < lo, lo, x);
    const v8 y = x + x;
    v8 kf = (y * bc(1.44269504088896341f) + shifter) - shifter; /* round(y / ln2) */
    kf = vsel(kf == kf, kf, bc(0.0f));                            /* NaN: any k (t is NaN) */
    v8 t = y - kf * bc(0.693145751953125f);                       /* y = k ln2 + t, */
    t = t - kf * bc(1.42860682030941723e-06f);                    /* ln2 in two parts */
    /* e^t - 1 = t + t^2/2! + ... + t^7/7!, |t| <= ln2 / 2 */
    const v8 q = t * (bc(1.0f) + t * (bc(0.5f) + t * (bc(1.66666672e-1f) + t * (bc(4.16666679e-2f)
                 + t * (bc(8.33333377e-3f) + t * (bc(1.38888892e-3f) + t * bc(1.98412701e-4f)))))));
    const v8i k = __builtin_convertvector(kf, v8i);
    const v8 s = (v8)((k + 127) << 23); /* 2^k, k in [-26, 26] */
    const v8 m = (s - bc(1.0f)) + s * q;
    return m / (m + bc(2.0f));
}

/* tanh in place over n values, n a multiple of 8 */
static void block_tanh(float *v, int n) {
    for (int r = 0; r + 8 <= n; r += 8) st(v + r, vtanh(ld(v + r)));
}

/*
 * out[o][r] = bias[o] + sum_i M(o, i) in[i][r] for a block (EXO_RB rows), M(o, i) =
 * W[o * so + i * si]: the layer's W (so = ni, si = 1) or its transpose (so = 1, si = no).
 * Four outputs times 24 rows at a time: twelve accumulators in registers (enough to hide
 * the multiply-add's latency on both units), each input row loaded once for all four.
 */
static void block_gemm(int no, int ni, const float *W, long so, long si, const float *bias,
                       const float *in, float *out) {
    int o = 0;
    for (; o + 4 <= no; o += 4) {
        for (int rb = 0; rb < EXO_RB; rb += 24) {
            v8 a[4][3];
            for (int k = 0; k < 4; ++k) {
                const v8 b = bc(bias ? bias[o + k] : 0.0f);
                a[k][0] = b; a[k][1] = b; a[k][2] = b;
            }
            for (int i = 0; i < ni; ++i) {
                const float *row = in + (size_t)i * EXO_RB + rb;
                const v8 x0 = ld(row), x1 = ld(row + 8), x2 = ld(row + 16);
                for (int k = 0; k < 4; ++k) {
                    const v8 w = bc(W[(o + k) * so + i * si]);
                    a[k][0] += w * x0; a[k][1] += w * x1; a[k][2] += w * x2;
                }
            }
            for (int k = 0; k < 4; ++k) {
                float *y = out + (size_t)(o + k) * EXO_RB + rb;
                st(y, a[k][0]); st(y + 8, a[k][1]); st(y + 16, a[k][2]);
            }
        }
    }
    for (; o < no; ++o) {
        const float b0 = bias ? bias[o] : 0.0f;
        for (int rb = 0; rb < EXO_RB; rb += 24) {
            v8 a0 = bc(b0), a1 = a0, a2 = a0;
            for (int i = 0; i < ni; ++i) {
                const float *row = in + (size_t)i * EXO_RB + rb;
                const v8 w = bc(W[o * so + i * si]);
                a0 += w * ld(row); a1 += w * ld(row + 8); a2 += w * ld(row + 16);
            }
            float *y = out + (size_t)o * EXO_RB + rb;
            st(y, a0); st(y + 8, a1); st(y + 16, a2);
        }
    }
}

/* The weight gradient's partial sums over a block, added lane by lane to lanes (eight
 * floats per weight, then per bias, in the params' layout): lW[o][i] += d[o][r] in[i][r]
 * over the block's rows r = 8 j + lane, lb[o] += d[o][r].  Two outputs times four inputs at
 * a time. */
static inline void addl(float *p, v8 v) { st(p, ld(p) + v); }

static void block_wgrad(int no, int ni, const float *d, const float *in, float *lW,
                        float *lb) {
    for (int o = 0; o < no; ++o) {
        v8 s = bc(0.0f);
        for (int r = 0; r < EXO_RB; r += 8) s += ld(d + (size_t)o * EXO_RB + r);
        addl(lb + 8 * o, s);
    }
    int o = 0;
    for (; o + 2 <= no; o += 2) {
        const float *d0 = d + (size_t)o * EXO_RB, *d1 = d0 + EXO_RB;
        int i = 0;
        for (; i + 4 <= ni; i += 4) {
            const float *x = in + (size_t)i * EXO_RB;
            v8 a0 = bc(0.0f), a1 = a0, a2 = a0, a3 = a0, c0 = a0, c1 = a0, c2 = a0, c3 = a0;
            for (int r = 0; r < EXO_RB; r += 8) {
                const v8 p = ld(d0 + r), q = ld(d1 + r);
                const v8 x0 = ld(x + r), x1 = ld(x + EXO_RB + r), x2 = ld(x + 2 * EXO_RB + r),
                         x3 = ld(x + 3 * EXO_RB + r);
                a0 += p * x0; a1 += p * x1; a2 += p * x2; a3 += p * x3;
                c0 += q * x0; c1 += q * x1; c2 += q * x2; c3 += q * x3;
            }
            float *g0 = lW + 8 * ((size_t)o * ni + i), *g1 = g0 + 8 * (size_t)ni;
            addl(g0, a0); addl(g0 + 8, a1); addl(g0 + 16, a2); addl(g0 + 24, a3);
            addl(g1, c0); addl(g1 + 8, c1); addl(g1 + 16, c2); addl(g1 + 24, c3);
        }
        for (; i < ni; ++i) {
            const float *x = in + (size_t)i * EXO_RB;
            v8 a0 = bc(0.0f), c0 = a0;
            for (int r = 0; r < EXO_RB; r += 8) {
                const v8 x0 = ld(x + r);
                a0 += ld(d0 + r) * x0; c0 += ld(d1 + r) * x0;
            }
            addl(lW + 8 * ((size_t)o * ni + i), a0);
            addl(lW + 8 * ((size_t)(o + 1) * ni + i), c0);
        }
    }
    for (; o < no; ++o) {
        const float *d0 = d + (size_t)o * EXO_RB;
        for (int i = 0; i < ni; ++i) {
            const float *x = in + (size_t)i * EXO_RB;
            v8 a0 = bc(0.0f);
            for (int r = 0; r < EXO_RB; r += 8) a0 += ld(d0 + r) * ld(x + r);
            addl(lW + 8 * ((size_t)o * ni + i), a0);
        }
    }
}

/*
 * Over rows [0, rows) of X (rows x sizes[0], row-major) and Y (rows x sizes[n_layers]):
 * adds sum((yhat - y)^2) to *loss and, when grad is not NULL, scale * d/dparams of it to
 * grad (double, the params' layout: per layer W (out x in, row-major) then b).
 * work holds (n_layers + 3) * EXO_MAXW * EXO_RB + 8 * n_params floats.  The weight
 * gradient's terms are summed in float32 in eight lanes over the call's rows (a lane every
 * eighth row), and the lanes in float64 at the end.  Returns 0, or -1 when a layer is
 * wider than EXO_MAXW or there are more than 64 layers.
 */
int exo_mlp_grad(int n_layers, const int *sizes, const float *params, const float *X,
                 const float *Y, long rows, float scale, double *grad, double *loss,
                 float *work) {
    if (n_layers < 1 || n_layers > 64) return -1;
    for (int l = 0; l <= n_layers; ++l)
        if (sizes[l] > EXO_MAXW || sizes[l] < 1) return -1;
    const int n_in = sizes[0], n_out = sizes[n_layers];
    size_t offs[64], n_par = 0;
    for (int l = 0; l < n_layers; ++l) {
        offs[l] = n_par;
        n_par += (size_t)sizes[l + 1] * sizes[l] + sizes[l + 1];
    }
    float *act = work; /* act[l]: layer l's output (l = 0: the input), feature-major */
    float *d = work + (size_t)(n_layers + 1) * EXO_MAXW * EXO_RB;
    float *d2 = d + (size_t)EXO_MAXW * EXO_RB;
    float *lanes = d2 + (size_t)EXO_MAXW * EXO_RB;
    if (grad) memset(lanes, 0, 8 * n_par * sizeof(float));
    double total = 0.0;
    for (long r0 = 0; r0 < rows; r0 += EXO_RB) {
        const int nb = rows - r0 < EXO_RB ? (int)(rows - r0) : EXO_RB;
        for (int i = 0; i < n_in; ++i) {
            for (int r = 0; r < nb; ++r) act[i * EXO_RB + r] = X[(r0 + r) * n_in + i];
            for (int r = nb; r < EXO_RB; ++r) act[i * EXO_RB + r] = 0.0f;
        }
        for (int l = 0; l < n_layers; ++l) { /* forward */
            const int ni = sizes[l], no = sizes[l + 1];
            const float *W = params + offs[l];
            float *out = act + (size_t)(l + 1) * EXO_MAXW * EXO_RB;
            block_gemm(no, ni, W, ni, 1, W + (size_t)no * ni,
                       act + (size_t)l * EXO_MAXW * EXO_RB, out);
            if (l + 1 < n_layers) block_tanh(out, no * EXO_RB);
        }
        /* the error, and d(scale * loss)/d(output); padded rows get d = 0 */
        const float *yh = act + (size_t)n_layers * EXO_MAXW * EXO_RB;
        for (int o = 0; o < n_out; ++o) {
            double part = 0.0;
            for (int r = 0; r < nb; ++r) {
                float e = yh[o * EXO_RB + r] - Y[(r0 + r) * n_out + o];
                part += (double)e * (double)e;
                d[o * EXO_RB + r] = 2.0f * scale * e;
            }
            for (int r = nb; r < EXO_RB; ++r) d[o * EXO_RB + r] = 0.0f;
            total += part;
        }
        if (!grad) continue;
        for (int l = n_layers - 1; l >= 0; --l) { /* backward, last layer first */
            const int ni = sizes[l], no = sizes[l + 1];
            const float *W = params + offs[l];
            const float *in = act + (size_t)l * EXO_MAXW * EXO_RB;
            float *lW = lanes + 8 * offs[l];
            block_wgrad(no, ni, d, in, lW, lW + 8 * (size_t)no * ni);
            if (l == 0) break;
            /* d for the layer below: (W^T d) * (1 - a^2), a = tanh of that layer */
            block_gemm(ni, no, W, 1, ni, NULL, d, d2);
            for (int k = 0; k < ni * EXO_RB; ++k) d2[k] *= 1.0f - in[k] * in[k];
            float *tmp = d; d = d2; d2 = tmp;
        }
    }
    if (grad)
        for (size_t k = 0; k < n_par; ++k) grad[k] += hsum(ld(lanes + 8 * k));
    *loss += total;
    return 0;
}

/* the tanh of the kernel on n values, in place (for its test) */
void exo_block_tanh(float *v, int n) {
    int r = 0;
    for (; r + 8 <= n; r += 8) st(v + r, vtanh(ld(v + r)));
    if (r < n) {
        float pad[8] = {0};
        memcpy(pad, v + r, (size_t)(n - r) * sizeof(float));
        st(pad, vtanh(ld(pad)));
        memcpy(v + r, pad, (size_t)(n - r) * sizeof(float));
    }
}

/*
 * The machine's float32 multiply-add rate on one thread: n rounds of 16 x 8 independent
 * a = a * m + c chains (enough to cover the latency of the vector units), 2 flops each.
 * Returns a sum of the chains, so the compiler keeps the work.
 */
float exo_fma_peak(long n) {
    float a[128];
    for (int k = 0; k < 128; ++k) a[k] = 1.0f + 1e-3f * (float)k;
    const float m = 0.999999f, c = 1e-6f;
    for (long i = 0; i < n; ++i)
        for (int k = 0; k < 128; ++k) a[k] = a[k] * m + c;
    float s = 0.0f;
    for (int k = 0; k < 128; ++k) s += a[k];
    return s;
}
