/*
 * Gauss-Newton SQP for the exo NMPC (box constraints on the input moves).
 *
 *   min_z  || r(z) ||^2     s.t.  -du_max <= z_i <= du_max
 *
 * r(z) and its Jacobian J come from the CasADi-generated function nmpc_rj (one call per
 * iterate); the iteration itself is gn.h's, shared with the coupled NMPC.  The desired
 * state y_d (Eqs. 8-9) is computed by the generated function nmpc_target.
 *
 * Buffers (doubles), laid out by the tables of exo/native/layout.py, whose offsets reach this
 * file as EXO_STAT_*, EXO_STEP_*, EXO_OUT_* in the generated exo_dims.h:
 *   stat = the problem's constants (h, pr, w, r2s, c1, c2, lever, du_max, tol, max_iter,
 *          lag: the torque lag's coefficients, zeros for none)
 *   step = what changes every control step (x0, uprev, tint, tintd, tpred: the torque the
 *          prediction adds to T_R, = tint unless a disturbance estimate is added; applied;
 *          ta: the torque on the joints where the first move takes over)
 *   z    = NZ input moves: in the warm start, out the solution
 *   out  = the result (u0, iterations, cost, status)
 * The line-search constants LS_* come from the same header.
 * Not thread-safe (static work arrays): one solver per process.
 */
#include <math.h>
#include <string.h>
#include "exo_dims.h"
#include "exo_generated.h"

#define GN_NZ EXO_NZ
#define GN_NR EXO_NR
#include "gn.h"

static casadi_int iw_rj[EXO_RJ_SZ_IW + 1], iw_tg[EXO_TG_SZ_IW + 1];
static casadi_real w_rj[EXO_RJ_SZ_W + 1], w_tg[EXO_TG_SZ_W + 1];
static double YD[6];

struct rj_ctx { const double *stat, *step; };

static int eval_rj(void *ctx, const double *z, double *r, double *jac) {
    const struct rj_ctx *c = ctx;
    const double *stat = c->stat, *step = c->step;
    const double *arg[EXO_RJ_SZ_ARG + 1];
    double *res[EXO_RJ_SZ_RES + 1];
    arg[0] = z; arg[1] = step + EXO_STEP_X0; arg[2] = step + EXO_STEP_UPREV;
    arg[3] = step + EXO_STEP_TPRED; arg[4] = YD;
    arg[5] = stat + EXO_STAT_H; arg[6] = stat + EXO_STAT_PR; arg[7] = stat + EXO_STAT_W;
    arg[8] = stat + EXO_STAT_R2S; arg[9] = step + EXO_STEP_TA; arg[10] = stat + EXO_STAT_LAG;
    res[0] = r; res[1] = jac;
    return nmpc_rj(arg, res, iw_rj, w_rj, 0);
}

int exo_nmpc_solve(const double *stat, const double *step, double *z, double *out) {
    {
        const double *arg[EXO_TG_SZ_ARG + 1];
        double *res[EXO_TG_SZ_RES + 1];
        arg[0] = step + EXO_STEP_X0; arg[1] = step + EXO_STEP_TINT;
        arg[2] = step + EXO_STEP_TINTD;
        arg[3] = stat + EXO_STAT_C1; arg[4] = stat + EXO_STAT_C2; arg[5] = stat + EXO_STAT_LEVER;
        res[0] = YD;
        nmpc_target(arg, res, iw_tg, w_tg, 0);
    }
    struct rj_ctx ctx = {stat, step};
    int iters;
    double cost;
    int status = gn_solve(eval_rj, &ctx, z, stat[EXO_STAT_DU_MAX], stat[EXO_STAT_TOL],
                          (int)stat[EXO_STAT_MAX_ITER], &iters, &cost);
    for (int j = 0; j < 3; ++j) out[EXO_OUT_U0 + j] = step[EXO_STEP_UPREV + j] + z[j];
    out[EXO_OUT_ITERATIONS] = iters;
    out[EXO_OUT_COST] = cost;
    out[EXO_OUT_STATUS] = status;
    return status;
}

/* Offset-free NMPC (exo/nmpc/observer.py).  exo_observer_update moves the disturbance estimate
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
