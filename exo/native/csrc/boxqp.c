/* The box QP of boxqp.h behind one exported call (the coupled NMPC's Python SQP). */
#include "boxqp.h"

int exo_box_qp(int n, const double *H, const double *g, const double *lb, const double *ub,
               double *p) {
    return box_qp(n, H, g, lb, ub, p);
}
