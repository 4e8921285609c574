/*
 * Gauss-Newton SQP for the exo NMPC (box constraints on the input moves).
 *
 *   min_z  || r(z) ||^2     s.t.  -du_max <= z_i <= du_max
 *
 * r(z) and its Jacobian J come from the CasADi-generated function nmpc_rj (one call per
 * iterate).  Each iteration solves the Gauss-Newton QP
 *
 *   min_p  1/2 p' H p + g' p,   H = J'J,  g = J'r,   lb - z <= p <= ub - z
 *
 * with a primal active-set method (exact for a convex box QP, finite), then takes an
 * Armijo step on the true cost.  A fixed point (p = 0) satisfies the KKT conditions of the
 * original problem, since g is its exact gradient.  The desired state y_d (Eqs. 8-9) is
 * computed by the generated function nmpc_target.
 *
 * Buffers (doubles), laid out by the tables of exo/layout.py, whose offsets reach this
 * file as EXO_STAT_*, EXO_STEP_*, EXO_OUT_* in the generated exo_dims.h:
 *   stat = the problem's constants (h, pr, w, r2s, c1, c2, lever, du_max, tol, max_iter,
 *          lag: the torque lag's coefficients, zeros for none)
 *   step = what changes every control step (x0, uprev, tint, tintd, tpred: the torque the
 *          prediction adds to T_R, = tint unless a disturbance estimate is added; applied;
 *          ta: the torque on the joints where the first move takes over)
 *   z    = NZ input moves: in the warm start, out the solution
 *   out  = the result (u0, iterations, cost, status)
 * The line-search constants LS_* come from the same header.
 * Steps smaller than LS_FREE_STEP, or predicting a relative decrease below
 * LS_FREE_DECREASE, are taken whole: there the cost's rounding error
 * (~1e-16 ||r||^2) exceeds the decrease a step can make, so the Gauss-Newton step, built
 * from the exact gradient J'r, is the more accurate guide.
 * Not thread-safe (static work arrays): one solver per process.
 */
#include <math.h>
#include <string.h>
#include "exo_dims.h"
#include "exo_generated.h"
#include "boxqp.h"

#define NZ EXO_NZ
#define NR EXO_NR

enum { ST_SOLVED = 0, ST_MAX_ITER = 1, ST_QP_FAILED = 2, ST_NONFINITE = 3, ST_LINESEARCH = 4 };

static casadi_int iw_rj[EXO_RJ_SZ_IW + 1], iw_tg[EXO_TG_SZ_IW + 1];
static casadi_real w_rj[EXO_RJ_SZ_W + 1], w_tg[EXO_TG_SZ_W + 1];
static double R[NR], J[NR * NZ], Rn[NR], Jn[NR * NZ];
static double H[NZ * NZ], G[NZ], P[NZ], ZN[NZ], YD[6];

static int eval_rj(const double *z, const double *stat, const double *step, double *r,
                   double *jac) {
    const double *arg[EXO_RJ_SZ_ARG + 1];
    double *res[EXO_RJ_SZ_RES + 1];
    arg[0] = z; arg[1] = step + EXO_STEP_X0; arg[2] = step + EXO_STEP_UPREV;
    arg[3] = step + EXO_STEP_TPRED; arg[4] = YD;
    arg[5] = stat + EXO_STAT_H; arg[6] = stat + EXO_STAT_PR; arg[7] = stat + EXO_STAT_W;
    arg[8] = stat + EXO_STAT_R2S; arg[9] = step + EXO_STEP_TA; arg[10] = stat + EXO_STAT_LAG;
    res[0] = r; res[1] = jac;
    return nmpc_rj(arg, res, iw_rj, w_rj, 0);
}

static double sumsq(const double *v, int n) {
    double s = 0.0;
    for (int i = 0; i < n; ++i) s += v[i] * v[i];
    return s;
}

int exo_nmpc_solve(const double *stat, const double *step, double *z, double *out) {
    const double du_max = stat[EXO_STAT_DU_MAX], tol = stat[EXO_STAT_TOL];
    const int max_iter = (int)stat[EXO_STAT_MAX_ITER];
    int status = ST_MAX_ITER, iters = 0;
    {
        const double *arg[EXO_TG_SZ_ARG + 1];
        double *res[EXO_TG_SZ_RES + 1];
        arg[0] = step + EXO_STEP_X0; arg[1] = step + EXO_STEP_TINT;
        arg[2] = step + EXO_STEP_TINTD;
        arg[3] = stat + EXO_STAT_C1; arg[4] = stat + EXO_STAT_C2; arg[5] = stat + EXO_STAT_LEVER;
        res[0] = YD;
        nmpc_target(arg, res, iw_tg, w_tg, 0);
    }
    for (int i = 0; i < NZ; ++i) {
        if (z[i] > du_max) z[i] = du_max;
        if (z[i] < -du_max) z[i] = -du_max;
    }
    eval_rj(z, stat, step, R, J);
    double cost = sumsq(R, NR);
    double lb[NZ], ub[NZ];
    while (iters < max_iter) {
        if (!isfinite(cost)) { status = ST_NONFINITE; break; }
        ++iters;
        for (int i = 0; i < NZ; ++i) {
            double gi = 0.0;
            for (int k = 0; k < NR; ++k) gi += J[k + NR * i] * R[k];
            G[i] = gi;
            for (int j = 0; j <= i; ++j) {
                double hij = 0.0;
                for (int k = 0; k < NR; ++k) hij += J[k + NR * i] * J[k + NR * j];
                H[i + NZ * j] = hij;
                H[j + NZ * i] = hij;
            }
            lb[i] = -du_max - z[i];
            ub[i] = du_max - z[i];
        }
        if (box_qp(NZ, H, G, lb, ub, P) < 0) { status = ST_QP_FAILED; break; }
        double pmax = 0.0, slope = 0.0;
        for (int i = 0; i < NZ; ++i) {
            if (fabs(P[i]) > pmax) pmax = fabs(P[i]);
            slope += G[i] * P[i];
        }
        if (pmax < tol) {
            for (int i = 0; i < NZ; ++i) z[i] += P[i];
            status = ST_SOLVED;
            break;
        }
        double alpha = 1.0, cost_new = 0.0;
        int accepted = 0;
        /* Near the solution the cost cannot resolve the step (its change is below the
         * rounding of ||r||^2), so a line search would stall on noise: take full steps. */
        int full = pmax < LS_FREE_STEP || -slope <= LS_FREE_DECREASE * cost;
        for (int ls = 0; ls < LS_MAX_HALVINGS; ++ls) {
            for (int i = 0; i < NZ; ++i) ZN[i] = z[i] + alpha * P[i];
            eval_rj(ZN, stat, step, Rn, Jn);
            cost_new = sumsq(Rn, NR);
            /* Armijo on ||r||^2, whose directional derivative is 2 g'p */
            if (isfinite(cost_new) && (full || cost_new <= cost + LS_ARMIJO * alpha * slope)) {
                accepted = 1;
                break;
            }
            alpha *= 0.5;
        }
        if (!accepted) {
            /* no decrease left at machine precision: the iterate is optimal to rounding */
            status = (pmax < LS_STALL_FACTOR * tol) ? ST_SOLVED : ST_LINESEARCH;
            break;
        }
        memcpy(z, ZN, sizeof ZN);
        memcpy(R, Rn, sizeof R);
        memcpy(J, Jn, sizeof J);
        cost = cost_new;
    }
    for (int j = 0; j < 3; ++j) out[EXO_OUT_U0 + j] = step[EXO_STEP_UPREV + j] + z[j];
    out[EXO_OUT_ITERATIONS] = iters;
    out[EXO_OUT_COST] = cost;
    out[EXO_OUT_STATUS] = status;
    return status;
}

/* Offset-free NMPC (exo/observer.py).  exo_observer_update moves the disturbance estimate
 * d-hat (ob + EXO_OBSERVER_DH) by the step gain times the least-squares explanation of the
 * one-step prediction error (the generated nmpc_observer), bounded by the limit, when this
 * step follows the last; then records the state and T_int for the next step and writes the
 * prediction's torque tpred = tint + d-hat into the step buffer.
 * exo_nmpc_solve_offset_free is that update followed by the solve. */
static casadi_int iw_ob[EXO_OB_SZ_IW + 1];
static casadi_real w_ob[EXO_OB_SZ_W + 1];

int exo_observer_update(const double *stat, double *step, double *ob) {
    int rc = 0;
    if (ob[EXO_OBSERVER_FOLLOWS] != 0.0) {
        const double *arg[EXO_OB_SZ_ARG + 1];
        double *res[EXO_OB_SZ_RES + 1];
        double dn[3], xpred[6], g[18];
        arg[0] = ob + EXO_OBSERVER_XP; arg[1] = step + EXO_STEP_APPLIED;
        arg[2] = ob + EXO_OBSERVER_TP; arg[3] = ob + EXO_OBSERVER_DH;
        arg[4] = step + EXO_STEP_X0; arg[5] = stat + EXO_STAT_H; arg[6] = stat + EXO_STAT_PR;
        arg[7] = ob + EXO_OBSERVER_GAIN; arg[8] = ob + EXO_OBSERVER_WOUT;
        arg[9] = ob + EXO_OBSERVER_JMASK;
        res[0] = dn; res[1] = xpred; res[2] = g;
        rc = nmpc_observer(arg, res, iw_ob, w_ob, 0);
        if (rc == 0) {  /* on failure d-hat is kept */
            const double lim = ob[EXO_OBSERVER_LIMIT];
            for (int i = 0; i < 3; ++i) {
                double d = dn[i];
                if (d > lim) d = lim;
                if (d < -lim) d = -lim;
                ob[EXO_OBSERVER_DH + i] = d;
            }
        }
    }
    for (int i = 0; i < 6; ++i) ob[EXO_OBSERVER_XP + i] = step[EXO_STEP_X0 + i];
    for (int i = 0; i < 3; ++i) {
        ob[EXO_OBSERVER_TP + i] = step[EXO_STEP_TINT + i];
        step[EXO_STEP_TPRED + i] = step[EXO_STEP_TINT + i] + ob[EXO_OBSERVER_DH + i];
    }
    return rc;
}

int exo_nmpc_solve_offset_free(const double *stat, double *step, double *z, double *out,
                               double *ob) {
    (void)exo_observer_update(stat, step, ob);
    return exo_nmpc_solve(stat, step, z, out);
}
