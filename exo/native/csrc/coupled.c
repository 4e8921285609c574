/*
 * The interaction-aware NMPC's control step in C (exo/control/coupled.py holds the
 * derivation and the Python reference, operation for operation): the actuator model
 * (exo.model.world.ActuatorModel), the observer (the joint extended Kalman filter of the robot,
 * its disturbance and the person, JointObserver; or the person's steady-state filters,
 * HumanObserver, with the offset-free disturbance estimate), then the Gauss-Newton SQP
 * (gn.h) on the generated residual and Jacobian, warm-started from the last moves shifted.
 *
 * Compiled into the coupled NMPC's own library with its generated functions: CPL_RJ (the
 * residual r and Jacobian J) and CPL_MODEL (the one-step model x+, dx+/dd, dx+/d(x, d,
 * hum)); their sizes, CPL_NZ, CPL_NR and CPL_D (moves, rows, delay steps), and the
 * buffer's offsets EXO_CPL_* (exo.native.layout.coupled_layout), EXO_COUT_* and EXO_OBS_* come
 * from the generated exo_dims.h.  Both engines call exo_coupled_step: the Python loop
 * through ctypes, csrc/loop.c through the node's function pointer.  Not thread-safe
 * (static work arrays): one solver per process.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <string.h>
#include <time.h>
#include "exo_dims.h"
#include "exo_generated.h"

#define GN_NZ CPL_NZ
#define GN_NR CPL_NR
#include "gn.h"

#define B(f) (b + EXO_CPL_##f)
#define NS 18 /* the joint filter's state: theta_R, dtheta_R, d, theta_h, dtheta_h, ddtheta_h */

static casadi_int iw_rj[CPL_RJ_SZ_IW + 1], iw_md[CPL_MD_SZ_IW + 1];
static casadi_real w_rj[CPL_RJ_SZ_W + 1], w_md[CPL_MD_SZ_W + 1];

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void copy3(double *dst, const double *src) { memcpy(dst, src, 3 * sizeof(double)); }

static int eval_rj(void *ctx, const double *z, double *r, double *jac) {
    const double *b = ctx;
    const double *arg[CPL_RJ_SZ_ARG + 1];
    double *res[CPL_RJ_SZ_RES + 1];
    arg[0] = z; arg[1] = B(X0); arg[2] = B(HUM); arg[3] = B(PRE); arg[4] = B(TA);
    arg[5] = B(UPREV); arg[6] = B(DHAT); arg[7] = B(PR); arg[8] = B(PH); arg[9] = B(STRAP);
    arg[10] = B(LAG); arg[11] = B(H); arg[12] = B(WF); arg[13] = B(RM);
    res[0] = r; res[1] = jac;
    return CPL_RJ(arg, res, iw_rj, w_rj, 0);
}

/* The last step by the model, from the state and person recorded then, under the mean
 * torque `applied` and d-hat: x+ (6), G = dx+/dd (6 x 3), F = dx+/d(x, d, hum) (6 x 18),
 * both column-major. */
static void model(const double *b, const double *applied, double *xpred, double *G, double *F) {
    const double *arg[CPL_MD_SZ_ARG + 1];
    double *res[CPL_MD_SZ_RES + 1];
    arg[0] = B(PREV_X); arg[1] = B(PREV_HUM); arg[2] = applied; arg[3] = B(DHAT);
    arg[4] = B(PR); arg[5] = B(STRAP); arg[6] = B(H);
    res[0] = xpred; res[1] = G; res[2] = F;
    CPL_MODEL(arg, res, iw_md, w_md, 0);
}

/* -- ActuatorModel ------------------------------------------------------------------ */

static void am_clip(const double *b, const double *in, double *out) {
    for (int j = 0; j < 3; ++j) {
        double v = in[j];
        if (b[EXO_CPL_AM_HAS_LIMIT] != 0.0) { /* np.clip */
            if (v < -b[EXO_CPL_AM_LIMIT + j]) v = -b[EXO_CPL_AM_LIMIT + j];
            if (v > b[EXO_CPL_AM_LIMIT + j]) v = b[EXO_CPL_AM_LIMIT + j];
        }
        out[j] = v;
    }
}

static void am_reset(double *b, const double *v) {
    for (int i = 0; i <= CPL_D; ++i) copy3(B(LINE) + 3 * i, v);
    copy3(B(APPLIED), v);
}

/* advance: sent joins the line; the mean torque the joints got over the last step */
static void am_advance(double *b, const double *sent, double *mean) {
    double *line = B(LINE), c[3], *ap = B(APPLIED);
    memmove(line, line + 3, 3 * (size_t)CPL_D * sizeof(double));
    copy3(line + 3 * CPL_D, sent);
    am_clip(b, line, c);
    for (int j = 0; j < 3; ++j) {
        mean[j] = c[j] + (ap[j] - c[j]) * b[EXO_CPL_AM_BETA + j];
        ap[j] = c[j] + (ap[j] - c[j]) * b[EXO_CPL_AM_E + j];
    }
}

/* through_delay: the means over the pending commands (PRE) and the torque after them (TA) */
static void am_through_delay(double *b) {
    double *ta = B(TA), c[3];
    copy3(ta, B(APPLIED));
    for (int i = 1; i <= CPL_D; ++i) {
        am_clip(b, B(LINE) + 3 * i, c);
        for (int j = 0; j < 3; ++j) {
            B(PRE)[3 * (i - 1) + j] = c[j] + (ta[j] - c[j]) * b[EXO_CPL_AM_BETA + j];
            ta[j] = c[j] + (ta[j] - c[j]) * b[EXO_CPL_AM_E + j];
        }
    }
}

/* -- small dense algebra (row-major) ------------------------------------------------- */

/* x = A^-1 rhs for n x n A (destroyed) and m right-hand sides (rows of rhs, n each,
 * destroyed into the solutions), by LU with partial pivoting as numpy's solve; -1 when A
 * is singular. */
static int lu_solve(double *A, int n, double *rhs, int m) {
    int piv[NS];
    for (int k = 0; k < n; ++k) {
        int p = k;
        for (int i = k + 1; i < n; ++i) if (fabs(A[i * n + k]) > fabs(A[p * n + k])) p = i;
        if (A[p * n + k] == 0.0) return -1;
        piv[k] = p;
        if (p != k)
            for (int j = 0; j < n; ++j) { double t = A[k * n + j]; A[k * n + j] = A[p * n + j]; A[p * n + j] = t; }
        for (int i = k + 1; i < n; ++i) {
            double f = A[i * n + k] / A[k * n + k];
            A[i * n + k] = f;
            for (int j = k + 1; j < n; ++j) A[i * n + j] -= f * A[k * n + j];
        }
    }
    for (int r = 0; r < m; ++r) {
        double *x = rhs + r * n;
        for (int k = 0; k < n; ++k) /* the row exchanges first (L is stored permuted) */
            if (piv[k] != k) { double t = x[k]; x[k] = x[piv[k]]; x[piv[k]] = t; }
        for (int k = 0; k < n; ++k)
            for (int i = k + 1; i < n; ++i) x[i] -= A[i * n + k] * x[k];
        for (int k = n - 1; k >= 0; --k) {
            double s = x[k];
            for (int j = k + 1; j < n; ++j) s -= A[k * n + j] * x[j];
            x[k] = s / A[k * n + k];
        }
    }
    return 0;
}

/* -- the observers ---------------------------------------------------------------- */

/* JointObserver.start: the person moves with the robot, the straps hold T_int */
static void joint_start(double *b, const double *x, const double *tint) {
    double *s = B(S), *P = B(P);
    static const double diag[6] = {1e-8, 1e-2, 25.0, 1e-6, 1e-2, 1.0};
    memset(s, 0, NS * sizeof(double));
    memcpy(s, x, 6 * sizeof(double));
    for (int i = 0; i < 3; ++i) {
        s[9 + i] = x[i] + tint[i] / B(STRAP)[i];
        s[12 + i] = x[3 + i];
    }
    memset(P, 0, NS * NS * sizeof(double));
    for (int i = 0; i < NS; ++i) P[i * NS + i] = diag[i / 3];
    b[EXO_CPL_JSTARTED] = 1.0;
}

/* The structure the update exploits (row-major 18 x 18 P):
 *   Phi = [F (6 x 18); 0 I3 0 (the disturbance held); 0 0 Fh (the person's triple
 *   integrators, 9 x 9)], and each row of H touches at most four states: row i < 3 the
 *   robot's angle i, row 3 + i the strap torque -K theta_R - B dtheta_R + K theta_h + B
 *   dtheta_h of joint i.  Every product below is the dense one of JointObserver.update with
 *   the zeros of Phi and H skipped (the sums in another order: equal to rounding). */

/* y = H v for a state-sized column v (stride: v's step between states) */
static void h_times(const double *st, const double *v, int stride, double *y) {
    for (int i = 0; i < 3; ++i) {
        y[i] = v[i * stride];
        y[3 + i] = -st[i] * v[i * stride] - st[3 + i] * v[(3 + i) * stride]
                   + st[i] * v[(9 + i) * stride] + st[3 + i] * v[(12 + i) * stride];
    }
}

/* JointObserver.update: the prior through Phi, the gain, the correction, and Joseph's
 * form A P A' + Kg R Kg' (A = I - Kg H), symmetrised. */
static int joint_update(double *b, const double *xpred, const double *F, const double *theta,
                        const double *tint) {
    static double T[NS * NS], Pn[NS * NS], AP[NS * NS];
    double prior[NS], HP[6 * NS], PHt[NS * 6], S[36], X[6 * NS], Kg[NS * 6], innov[6];
    double *s = B(S), *P = B(P);
    const double *Fh = B(FH), *Q = B(Q), *R = B(R), *st = B(STRAP);
    int fh_n[9], fh_j[9][9]; /* Fh's nonzeros per row */
    for (int i = 0; i < 9; ++i) {
        fh_n[i] = 0;
        for (int j = 0; j < 9; ++j) if (Fh[i * 9 + j] != 0.0) fh_j[i][fh_n[i]++] = j;
    }
    memcpy(prior, xpred, 6 * sizeof(double));
    for (int i = 6; i < 9; ++i) prior[i] = s[i];
    for (int i = 0; i < 9; ++i) {
        double v = 0.0;
        for (int a = 0; a < fh_n[i]; ++a) v += Fh[i * 9 + fh_j[i][a]] * s[9 + fh_j[i][a]];
        prior[9 + i] = v;
    }
    /* T = Phi P */
    for (int i = 0; i < 6; ++i)
        for (int j = 0; j < NS; ++j) {
            double v = 0.0;
            for (int k = 0; k < NS; ++k) v += F[k * 6 + i] * P[k * NS + j];
            T[i * NS + j] = v;
        }
    memcpy(T + 6 * NS, P + 6 * NS, 3 * NS * sizeof(double));
    for (int i = 0; i < 9; ++i)
        for (int j = 0; j < NS; ++j) {
            double v = 0.0;
            for (int a = 0; a < fh_n[i]; ++a) v += Fh[i * 9 + fh_j[i][a]] * P[(9 + fh_j[i][a]) * NS + j];
            T[(9 + i) * NS + j] = v;
        }
    /* Pn = T Phi' + Q */
    for (int i = 0; i < NS; ++i) {
        const double *Ti = T + i * NS;
        for (int j = 0; j < 6; ++j) {
            double v = 0.0;
            for (int k = 0; k < NS; ++k) v += Ti[k] * F[k * 6 + j];
            Pn[i * NS + j] = v;
        }
        for (int j = 6; j < 9; ++j) Pn[i * NS + j] = Ti[j];
        for (int j = 0; j < 9; ++j) {
            double v = 0.0;
            for (int a = 0; a < fh_n[j]; ++a) v += Ti[9 + fh_j[j][a]] * Fh[j * 9 + fh_j[j][a]];
            Pn[i * NS + 9 + j] = v;
        }
        for (int j = 0; j < NS; ++j) Pn[i * NS + j] += Q[i * NS + j];
    }
    /* HP = H Pn (6 x 18) and S = HP H' + R */
    for (int j = 0; j < NS; ++j) {
        double y[6];
        h_times(st, Pn + j, NS, y);
        for (int i = 0; i < 6; ++i) HP[i * NS + j] = y[i];
    }
    for (int i = 0; i < 6; ++i) {
        double y[6];
        h_times(st, HP + i * NS, 1, y);
        for (int j = 0; j < 6; ++j) S[i * 6 + j] = y[j] + (i == j ? R[i] : 0.0);
    }
    /* Kg = solve(S, HP)': X = S^-1 HP column by column (HP's columns are the rows of HP') */
    for (int j = 0; j < NS; ++j)
        for (int i = 0; i < 6; ++i) X[j * 6 + i] = HP[i * NS + j];
    if (lu_solve(S, 6, X, NS) != 0) return -1;
    memcpy(Kg, X, sizeof Kg);
    {
        double y[6];
        h_times(st, prior, 1, y);
        for (int i = 0; i < 6; ++i) innov[i] = (i < 3 ? theta[i] : tint[i - 3]) - y[i];
    }
    for (int i = 0; i < NS; ++i) {
        double v = 0.0;
        for (int j = 0; j < 6; ++j) v += Kg[i * 6 + j] * innov[j];
        s[i] = prior[i] + v;
    }
    /* AP = A Pn = Pn - Kg HP */
    for (int i = 0; i < NS; ++i)
        for (int j = 0; j < NS; ++j) {
            double v = 0.0;
            for (int k = 0; k < 6; ++k) v += Kg[i * 6 + k] * HP[k * NS + j];
            AP[i * NS + j] = Pn[i * NS + j] - v;
        }
    /* AP A' = AP - (AP H') Kg', then + Kg R Kg' */
    for (int i = 0; i < NS; ++i) h_times(st, AP + i * NS, 1, PHt + i * 6);
    for (int i = 0; i < NS; ++i)
        for (int j = 0; j < NS; ++j) {
            double v = 0.0, w = 0.0;
            for (int k = 0; k < 6; ++k) {
                v += PHt[i * 6 + k] * Kg[j * 6 + k];
                w += Kg[i * 6 + k] * R[k] * Kg[j * 6 + k];
            }
            Pn[i * NS + j] = AP[i * NS + j] - v + w;
        }
    for (int i = 0; i < NS; ++i)
        for (int j = 0; j < NS; ++j) P[i * NS + j] = 0.5 * (Pn[i * NS + j] + Pn[j * NS + i]);
    return 0;
}

/* HumanObserver.update: the person's (theta, dtheta, ddtheta) per joint from the straps'
 * deflection y = T_int + K theta_R + B dtheta_R; hs holds them as (theta[3], dtheta[3],
 * ddtheta[3]), the prediction's `hum` */
static void human_update(double *b, const double *x, const double *tint) {
    const double *st = B(STRAP);
    double *hs = B(HS);
    for (int i = 0; i < 3; ++i) {
        const double K = st[i], Bd = st[3 + i];
        const double y = tint[i] + K * x[i] + Bd * x[3 + i];
        if (b[EXO_CPL_HSTARTED] == 0.0) { /* the person moves with the robot */
            hs[3 + i] = x[3 + i];
            hs[i] = (y - Bd * x[3 + i]) / K;
            hs[6 + i] = 0.0;
            continue;
        }
        const double *Fi = B(HF) + 9 * i, *Hi = B(HH) + 3 * i, *Li = B(HL) + 3 * i;
        const double s3[3] = {hs[i], hs[3 + i], hs[6 + i]};
        double pr[3];
        for (int r = 0; r < 3; ++r) pr[r] = Fi[3 * r] * s3[0] + Fi[3 * r + 1] * s3[1] + Fi[3 * r + 2] * s3[2];
        const double inn = y - (Hi[0] * pr[0] + Hi[1] * pr[1] + Hi[2] * pr[2]);
        for (int r = 0; r < 3; ++r) hs[3 * r + i] = pr[r] + Li[r] * inn;
    }
    b[EXO_CPL_HSTARTED] = 1.0;
}

/* The offset-free estimate's update (exo/nmpc/observer.py) on this model: d-hat moves by the
 * step gain times the least-squares explanation of x - x+ through G, bounded. */
static void estimate(double *b, const double *x, const double *xpred, const double *G) {
    const double *wout = B(WOUT), *jm = B(JMASK);
    double Gs[18], A[9], rhs[3], lim = b[EXO_CPL_LIMIT];
    for (int i = 0; i < 6; ++i)
        for (int j = 0; j < 3; ++j) Gs[i * 3 + j] = wout[i] * G[j * 6 + i] * jm[j];
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) {
            double v = 0.0;
            for (int k = 0; k < 6; ++k) v += Gs[k * 3 + i] * Gs[k * 3 + j];
            A[i * 3 + j] = v + (i == j ? 1.0 - jm[i] : 0.0);
        }
        double v = 0.0;
        for (int k = 0; k < 6; ++k) v += Gs[k * 3 + i] * (wout[k] * (x[k] - xpred[k]));
        rhs[i] = v;
    }
    if (lu_solve(A, 3, rhs, 1) != 0) return;
    for (int i = 0; i < 3; ++i) {
        double d = B(DHAT)[i] + b[EXO_CPL_GAIN] * rhs[i];
        if (d < -lim) d = -lim;
        if (d > lim) d = lim;
        B(DHAT)[i] = d;
    }
}

/* -- the step ------------------------------------------------------------------------ */

/* CoupledController.step at time t: obs is the observation (EXO_OBS_*), applied the torque
 * the robot got over the last step when it is not obs's previous T_R (NULL: that one);
 * out: EXO_COUT_*.  Returns the solve's status. */
int exo_coupled_step(double *b, double t, const double *obs, const double *applied, double *out) {
    const double h = b[EXO_CPL_H];
    const int follows = b[EXO_CPL_HAS_T] != 0.0 && fabs(t - b[EXO_CPL_T_LAST] - h) < 1e-6 * h;
    b[EXO_CPL_HAS_T] = 1.0;
    b[EXO_CPL_T_LAST] = t;
    const double *sent = applied != NULL ? applied : obs + EXO_OBS_TR_PREV;
    double got[3], x[6], xpred[6], G[18], F[6 * NS];
    if (b[EXO_CPL_AM] == 0.0) {
        copy3(got, sent);
        copy3(B(TA), sent);
    } else {
        if (follows) {
            am_advance(b, sent, got);
        } else {
            am_reset(b, sent);
            copy3(got, sent);
        }
        am_through_delay(b);
    }
    memcpy(x, obs + EXO_OBS_THETA, 6 * sizeof(double));
    double *hum;
    if (b[EXO_CPL_JOINT] != 0.0) { /* the robot and the person, estimated together */
        double *s = B(S);
        if (follows && b[EXO_CPL_HAS_PREV] != 0.0 && b[EXO_CPL_JSTARTED] != 0.0) {
            model(b, got, xpred, G, F);
            joint_update(b, xpred, F, x, obs + EXO_OBS_TINT);
            const double lim = b[EXO_CPL_LIMIT];
            for (int i = 6; i < 9; ++i) {
                if (s[i] < -lim) s[i] = -lim;
                if (s[i] > lim) s[i] = lim;
            }
        } else {
            joint_start(b, x, obs + EXO_OBS_TINT);
        }
        memcpy(x, s, 6 * sizeof(double));
        copy3(B(DHAT), s + 6);
        hum = s + 9;
    } else {
        if (follows && b[EXO_CPL_HAS_PREV] != 0.0 && b[EXO_CPL_EST] != 0.0) {
            model(b, got, xpred, G, F);
            estimate(b, x, xpred, G);
        }
        human_update(b, x, obs + EXO_OBS_TINT);
        hum = B(HS);
    }
    memcpy(B(PREV_X), x, 6 * sizeof(double));
    memcpy(B(PREV_HUM), hum, 9 * sizeof(double));
    b[EXO_CPL_HAS_PREV] = 1.0;
    memcpy(B(X0), x, 6 * sizeof(double));
    memcpy(B(HUM), hum, 9 * sizeof(double));
    copy3(B(UPREV), obs + EXO_OBS_TR_PREV);
    double *z = B(Z);
    for (int i = 0; i < CPL_NZ - 3; ++i) z[i] = z[i + 3]; /* the last solution, one step on */
    for (int i = CPL_NZ - 3; i < CPL_NZ; ++i) z[i] = 0.0;
    int iters;
    double cost, t0 = now();
    int status = gn_solve(eval_rj, b, z, b[EXO_CPL_DU_MAX], b[EXO_CPL_TOL],
                          (int)b[EXO_CPL_MAX_ITER], &iters, &cost);
    out[EXO_COUT_SOLVE_TIME] = now() - t0;
    for (int j = 0; j < 3; ++j) out[EXO_COUT_U + j] = obs[EXO_OBS_TR_PREV + j] + z[j];
    out[EXO_COUT_ITERATIONS] = iters;
    out[EXO_COUT_COST] = cost;
    out[EXO_COUT_STATUS] = status;
    return status;
}
