/*
 * The box-constrained QP of the Gauss-Newton SQPs (csrc/gnsqp.c and the coupled NMPC's,
 * exo/control/coupled.py through boxqp.c):
 *
 *   min_p  1/2 p' H p + g' p,   lb <= p <= ub   (lb <= 0 <= ub, H positive definite)
 *
 * by a primal active-set method from p = 0 (exact for a convex box QP, finite).  Returns
 * the iterations (> 0), -1 when a reduced Hessian is not positive definite, -2 past the
 * iteration cap, -3 beyond EXO_QP_MAX variables.
 */
#ifndef EXO_BOXQP_H
#define EXO_BOXQP_H
#include <math.h>

#define EXO_QP_MAX 64

/* Cholesky solve of A x = b on the index set idx (A column-major n x n). */
static int chol_solve_sub(const double *A, int n, const int *idx, int m, const double *b,
                          double *x) {
    double L[EXO_QP_MAX * EXO_QP_MAX];
    for (int j = 0; j < m; ++j) {
        for (int i = j; i < m; ++i) {
            double s = A[idx[i] + n * idx[j]];
            for (int k = 0; k < j; ++k) s -= L[i + m * k] * L[j + m * k];
            if (i == j) {
                if (!(s > 0.0)) return -1;
                L[j + m * j] = sqrt(s);
            } else {
                L[i + m * j] = s / L[j + m * j];
            }
        }
    }
    double y[EXO_QP_MAX];
    for (int i = 0; i < m; ++i) {
        double s = b[i];
        for (int k = 0; k < i; ++k) s -= L[i + m * k] * y[k];
        y[i] = s / L[i + m * i];
    }
    for (int i = m - 1; i >= 0; --i) {
        double s = y[i];
        for (int k = i + 1; k < m; ++k) s -= L[k + m * i] * x[k];
        x[i] = s / L[i + m * i];
    }
    return 0;
}

/* Primal active-set method for min 1/2 p'Hp + g'p, lb <= p <= ub, starting at p = 0
 * (feasible since lb <= 0 <= ub).  state[i]: 0 free, -1 at lb, +1 at ub. */
static int box_qp(int nz, const double *Hm, const double *g, const double *lb,
                  const double *ub, double *p) {
    int state[EXO_QP_MAX], idx[EXO_QP_MAX], m;
    double rhs[EXO_QP_MAX], sol[EXO_QP_MAX], cand[EXO_QP_MAX];
    if (nz > EXO_QP_MAX) return -3;
    const double eps = 1e-14;
    for (int i = 0; i < nz; ++i) { p[i] = 0.0; state[i] = 0; }
    for (int it = 0; it < 4 * nz + 20; ++it) {
        m = 0;
        for (int i = 0; i < nz; ++i) if (state[i] == 0) idx[m++] = i;
        for (int a = 0; a < m; ++a) {
            int i = idx[a];
            double s = -g[i];
            for (int j = 0; j < nz; ++j) if (state[j] != 0) s -= Hm[i + nz * j] * p[j];
            rhs[a] = s;
        }
        if (m > 0 && chol_solve_sub(Hm, nz, idx, m, rhs, sol) != 0) return -1;
        for (int i = 0; i < nz; ++i) cand[i] = p[i];
        for (int a = 0; a < m; ++a) cand[idx[a]] = sol[a];
        /* largest feasible step toward cand */
        double alpha = 1.0;
        int block = -1, side = 0;
        for (int a = 0; a < m; ++a) {
            int i = idx[a];
            double d = cand[i] - p[i];
            if (d > eps && p[i] + d > ub[i]) {
                double t = (ub[i] - p[i]) / d;
                if (t < alpha) { alpha = t; block = i; side = 1; }
            } else if (d < -eps && p[i] + d < lb[i]) {
                double t = (lb[i] - p[i]) / d;
                if (t < alpha) { alpha = t; block = i; side = -1; }
            }
        }
        for (int a = 0; a < m; ++a) { int i = idx[a]; p[i] += alpha * (cand[i] - p[i]); }
        if (block >= 0) {
            state[block] = side;
            p[block] = side > 0 ? ub[block] : lb[block];
            continue;
        }
        /* at the subspace minimiser: check the bound multipliers */
        int worst = -1;
        double worst_val = -1e-12;
        for (int i = 0; i < nz; ++i) {
            if (state[i] == 0) continue;
            double gi = g[i];
            for (int j = 0; j < nz; ++j) gi += Hm[i + nz * j] * p[j];
            double lam = state[i] < 0 ? gi : -gi; /* >= 0 at optimum */
            if (lam < worst_val) { worst_val = lam; worst = i; }
        }
        if (worst < 0) return it + 1;
        state[worst] = 0;
    }
    return -2;
}

#endif
