/*
 * The Gauss-Newton SQP's iteration, shared by the paper's NMPC (gnsqp.c) and the coupled
 * NMPC (coupled.c):
 *
 *   min_z  || r(z) ||^2     s.t.  -du_max <= z_i <= du_max
 *
 * Each iteration solves the Gauss-Newton QP min_p 1/2 p' H p + g' p (H = J'J, g = J'r,
 * lb - z <= p <= ub - z) by boxqp.h's active-set method, then takes an Armijo step on the
 * true cost.  A fixed point (p = 0) satisfies the KKT conditions of the original problem,
 * since g is its exact gradient.  Steps smaller than LS_FREE_STEP, or predicting a
 * relative decrease below LS_FREE_DECREASE, are taken whole: there the cost's rounding
 * error (~1e-16 ||r||^2) exceeds the decrease a step can make, so the Gauss-Newton step,
 * built from the exact gradient J'r, is the more accurate guide.
 *
 * The includer defines GN_NZ and GN_NR (the sizes) and the line-search constants LS_*
 * (exo/native/layout.py's LINE_SEARCH, through the generated exo_dims.h); eval(ctx, z, r, J)
 * writes r (GN_NR) and J (GN_NR x GN_NZ, column-major).  Not thread-safe (static work).
 */
#ifndef EXO_GN_H
#define EXO_GN_H
#include <math.h>
#include <string.h>
#include "boxqp.h"

enum { ST_SOLVED = 0, ST_MAX_ITER = 1, ST_QP_FAILED = 2, ST_NONFINITE = 3, ST_LINESEARCH = 4 };

typedef int (*gn_eval)(void *ctx, const double *z, double *r, double *jac);

static double gn_R[GN_NR], gn_J[GN_NR * GN_NZ], gn_Rn[GN_NR], gn_Jn[GN_NR * GN_NZ];
static double gn_H[GN_NZ * GN_NZ], gn_G[GN_NZ], gn_P[GN_NZ], gn_ZN[GN_NZ];

static double gn_sumsq(const double *v, int n) {
    double s = 0.0;
    for (int i = 0; i < n; ++i) s += v[i] * v[i];
    return s;
}

/* From the warm start z (clipped into the box) to the solution in z; returns the status
 * (ST_*), the iterations and the final cost through the pointers. */
static int gn_solve(gn_eval eval, void *ctx, double *z, double du_max, double tol, int max_iter,
                    int *iters_out, double *cost_out) {
    int status = ST_MAX_ITER, iters = 0;
    for (int i = 0; i < GN_NZ; ++i) {
        if (z[i] > du_max) z[i] = du_max;
        if (z[i] < -du_max) z[i] = -du_max;
    }
    eval(ctx, z, gn_R, gn_J);
    double cost = gn_sumsq(gn_R, GN_NR);
    double lb[GN_NZ], ub[GN_NZ];
    while (iters < max_iter) {
        if (!isfinite(cost)) { status = ST_NONFINITE; break; }
        ++iters;
        for (int i = 0; i < GN_NZ; ++i) {
            double gi = 0.0;
            for (int k = 0; k < GN_NR; ++k) gi += gn_J[k + GN_NR * i] * gn_R[k];
            gn_G[i] = gi;
            for (int j = 0; j <= i; ++j) {
                double hij = 0.0;
                for (int k = 0; k < GN_NR; ++k) hij += gn_J[k + GN_NR * i] * gn_J[k + GN_NR * j];
                gn_H[i + GN_NZ * j] = hij;
                gn_H[j + GN_NZ * i] = hij;
            }
            lb[i] = -du_max - z[i];
            ub[i] = du_max - z[i];
        }
        if (box_qp(GN_NZ, gn_H, gn_G, lb, ub, gn_P) < 0) { status = ST_QP_FAILED; break; }
        double pmax = 0.0, slope = 0.0;
        for (int i = 0; i < GN_NZ; ++i) {
            if (fabs(gn_P[i]) > pmax) pmax = fabs(gn_P[i]);
            slope += gn_G[i] * gn_P[i];
        }
        if (pmax < tol) {
            for (int i = 0; i < GN_NZ; ++i) z[i] += gn_P[i];
            status = ST_SOLVED;
            break;
        }
        double alpha = 1.0, cost_new = 0.0;
        int accepted = 0;
        /* Near the solution the cost cannot resolve the step (its change is below the
         * rounding of ||r||^2), so a line search would stall on noise: take full steps. */
        int full = pmax < LS_FREE_STEP || -slope <= LS_FREE_DECREASE * cost;
        for (int ls = 0; ls < LS_MAX_HALVINGS; ++ls) {
            for (int i = 0; i < GN_NZ; ++i) gn_ZN[i] = z[i] + alpha * gn_P[i];
            eval(ctx, gn_ZN, gn_Rn, gn_Jn);
            cost_new = gn_sumsq(gn_Rn, GN_NR);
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
        memcpy(z, gn_ZN, sizeof gn_ZN);
        memcpy(gn_R, gn_Rn, sizeof gn_R);
        memcpy(gn_J, gn_Jn, sizeof gn_J);
        cost = cost_new;
    }
    *iters_out = iters;
    *cost_out = cost;
    return status;
}

#endif
