/*
 * The closed loop in C: one call runs a whole rollout (exo/sim/simulator.py's Python loop,
 * which stays as the reference, step for step and operation for operation, so the two
 * give the same series bit for bit).
 *
 * Each control step k: the divergence test on the joint angles; the observation (the
 * robot's state and T_int, or in a world what the sensors read, with the nominal human's
 * T_intd); the controller's step, timed; the recording; the command through the world's
 * actuator (delay line, torque limit, joints without a lag following at once); the
 * plant's calls (the generated plant_step or world_step), each with its reference row.
 *
 * The controllers are those of exo/hybrid/, as a tree of exo_ctl nodes: the NMPC
 * (gnsqp.c's solve, offset-free or not), Eq. 10's PI on an NMPC or on nothing, the
 * network alone and the hybrid (policy.c), the guard around a learned one with its NMPC
 * fallback or the held torque, DAgger's labeller (the learner drives, the NMPC
 * labels), and the coupled NMPC (coupled.c's step, through a pointer into its library).
 * Python fills every buffer (its controllers' own: their reset has run) and
 * reads them back; this file allocates nothing.  Not thread-safe (gnsqp.c's statics).
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stddef.h>
#include <string.h>
#include <time.h>
#include "exo_dims.h"
#include "exo_generated.h"

int exo_nmpc_solve(const double *stat, const double *step, double *z, double *out);
int exo_nmpc_solve_offset_free(const double *stat, double *step, double *z, double *out,
                               double *ob);
int exo_observer_update(const double *stat, double *step, double *ob);
int exo_pi_step(const double *O, const double *tint, const double *tintd, const double *par,
                double *s, double *prev, double *out);
int exo_mlp_limited(const int *sizes, int n_layers, const double *params, const double *x,
                    double *y, double *work, double rate, double *prev);
int exo_hybrid_step(const int *sizes, int n_layers, const double *params, const double *x,
                    const double *par, double *s, double *prev, double *out, double *work);
int exo_guard(int kind, int n, const double *x, const double *p, double limit);

/* The node kinds (EXO_CTL_*) and the structs exo_fn, exo_ctl, exo_rec and exo_loop are
 * generated into exo_dims.h from their one description, exo/native/layout.py's LOOP_STRUCTS, which
 * also builds their ctypes twins; exo_struct_layout below lets Python check the two agree. */

/* offsetof of every field and sizeof of every struct, in EXO_STRUCT_LAYOUT's order; returns
 * how many it wrote (n: the room in out). */
int exo_struct_layout(long long *out, int n) {
    int i = 0;
#define F(st, f) if (i < n) out[i] = (long long)offsetof(st, f); ++i;
#define S(st) if (i < n) out[i] = (long long)sizeof(st); ++i;
    EXO_STRUCT_LAYOUT(F, S)
#undef F
#undef S
    return i;
}

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static void copy3(double *dst, const double *src) { memcpy(dst, src, 3 * sizeof(double)); }

static void no_solve(exo_ctl *c) { c->solved = 0; }

/* ActuatorModel: the delay line, the lag (e, beta) and the torque limit. */
enum { AM_E = 0, AM_BETA = 3, AM_LIMIT = 6, AM_APPLIED = 9, AM_LINE = 12 };

static void am_clip(const exo_ctl *c, const double *in, double *out) {
    for (int j = 0; j < 3; ++j) {
        double v = in[j];
        if (c->am_has_limit) { /* np.clip */
            if (v < -c->am[AM_LIMIT + j]) v = -c->am[AM_LIMIT + j];
            if (v > c->am[AM_LIMIT + j]) v = c->am[AM_LIMIT + j];
        }
        out[j] = v;
    }
}

/* the torque over one step through the lag from ta under the command cc: its mean (into
 * mean) and its end value (into ta) */
static void am_lag(const exo_ctl *c, const double *cc, double *ta, double *mean) {
    for (int j = 0; j < 3; ++j) {
        mean[j] = cc[j] + (ta[j] - cc[j]) * c->am[AM_BETA + j];
        ta[j] = cc[j] + (ta[j] - cc[j]) * c->am[AM_E + j];
    }
}

static void am_reset(exo_ctl *c, const double *v) {
    for (int i = 0; i <= c->am_delay; ++i) copy3(c->am + AM_LINE + 3 * i, v);
    copy3(c->am + AM_APPLIED, v);
}

static void am_advance(exo_ctl *c, const double *sent, double *mean) {
    double *line = c->am + AM_LINE, cc[3];
    memmove(line, line + 3, 3 * (size_t)c->am_delay * sizeof(double));
    copy3(line + 3 * c->am_delay, sent);
    am_clip(c, line, cc);
    am_lag(c, cc, c->am + AM_APPLIED, mean);
}

/* GaussNewtonSolver._carry with ActuatorModel.through_delay: x0 carried over the pending
 * commands by the prediction's model (one RK4 step of nmpc_observer each), ta the torque
 * on the joints when this solve's first move takes over. */
static casadi_int iw_carry[EXO_OB_SZ_IW + 1];
static casadi_real w_carry[EXO_OB_SZ_W + 1];

static void am_carry(exo_ctl *c) {
    double *st = c->step, ta[3], cc[3], mean[3], dh[3], x[6], xpred[6], dn[3], g[18];
    double zeros[6] = {0, 0, 0, 0, 0, 0};
    copy3(ta, c->am + AM_APPLIED);
    for (int j = 0; j < 3; ++j) dh[j] = st[EXO_STEP_TPRED + j] - st[EXO_STEP_TINT + j];
    memcpy(x, st + EXO_STEP_X0, sizeof x);
    for (int i = 1; i <= c->am_delay; ++i) {
        am_clip(c, c->am + AM_LINE + 3 * i, cc);
        am_lag(c, cc, ta, mean);
        const double *arg[EXO_OB_SZ_ARG + 1];
        double *res[EXO_OB_SZ_RES + 1];
        arg[0] = x; arg[1] = mean; arg[2] = st + EXO_STEP_TINT; arg[3] = dh; arg[4] = x;
        arg[5] = c->stat + EXO_STAT_H; arg[6] = c->stat + EXO_STAT_PR;
        arg[7] = zeros; arg[8] = zeros; arg[9] = zeros; /* gain, wout, jmask: not in xpred */
        res[0] = dn; res[1] = xpred; res[2] = g;
        nmpc_observer(arg, res, iw_carry, w_carry, 0);
        memcpy(x, xpred, sizeof x);
    }
    if (c->am_delay > 0) memcpy(st + EXO_STEP_X0, x, sizeof x);
    copy3(st + EXO_STEP_TA, ta);
}

/* The warm start shifted one step, then the solve (offset_free: gnsqp.c updates the
 * estimate first), timed. */
static void solve(exo_ctl *c, int offset_free) {
    for (int i = 0; i < EXO_NZ - 3; ++i) c->z[i] = c->z[i + 3];
    for (int i = EXO_NZ - 3; i < EXO_NZ; ++i) c->z[i] = 0.0;
    double t0 = now();
    if (offset_free)
        exo_nmpc_solve_offset_free(c->stat, c->step, c->z, c->nout, c->ob);
    else
        exo_nmpc_solve(c->stat, c->step, c->z, c->nout);
    c->solve_time = now() - t0;
}

/* NmpcController.step with GaussNewtonSolver.solve (applied NULL: the observation's
 * previous T_R). */
static void nmpc_step(exo_ctl *c, int k, const double *obs, const double *applied, double *u) {
    double *st = c->step, mean[3];
    int follows = c->last_k == k - 1;
    c->last_k = k;
    memcpy(st + EXO_STEP_X0, obs + EXO_OBS_THETA, 6 * sizeof(double));
    copy3(st + EXO_STEP_UPREV, obs + EXO_OBS_TR_PREV);
    copy3(st + EXO_STEP_TINT, obs + EXO_OBS_TINT);
    copy3(st + EXO_STEP_TINTD, obs + EXO_OBS_TINTD);
    if (applied == NULL) applied = obs + EXO_OBS_TR_PREV;
    if (c->am != NULL) { /* the torque the joints got, and will get, from what it sent */
        if (follows) {
            am_advance(c, applied, mean);
        } else { /* a run's start, or after steps another controller sent */
            am_reset(c, applied);
            copy3(mean, applied);
        }
        applied = mean;
    }
    if (c->ob == NULL) {
        copy3(st + EXO_STEP_TPRED, st + EXO_STEP_TINT);
    } else {
        copy3(st + EXO_STEP_APPLIED, applied);
        c->ob[EXO_OBSERVER_FOLLOWS] = (follows && c->recorded) ? 1.0 : 0.0;
        c->recorded = 1;
    }
    if (c->am != NULL) { /* the estimate's update, the carried state, the solve alone */
        if (c->ob != NULL) exo_observer_update(c->stat, st, c->ob);
        am_carry(c);
        solve(c, 0);
    } else {
        solve(c, c->ob != NULL);
    }
    c->solved = 1;
    c->status = (int)c->nout[EXO_OUT_STATUS];
    c->iterations = (int)c->nout[EXO_OUT_ITERATIONS];
    copy3(u, c->nout + EXO_OUT_U0);
}

/* NmpcController.cold_start: zero moves, the estimator as after its reset. */
static void nmpc_cold_start(exo_ctl *c) {
    for (int i = 0; i < EXO_NZ; ++i) c->z[i] = 0.0;
    if (c->ob != NULL) {
        for (int i = 0; i < 6; ++i) c->ob[EXO_OBSERVER_XP + i] = 0.0;
        for (int i = 0; i < 3; ++i) c->ob[EXO_OBSERVER_TP + i] = c->ob[EXO_OBSERVER_DH + i] = 0.0;
        c->ob[EXO_OBSERVER_FOLLOWS] = 0.0;
        c->recorded = 0;
    }
}

/* The coupled NMPC (csrc/coupled.c, in its own library: the node holds its step's address
 * and its buffer; its result goes to nout, laid out as EXO_COUT_*). */
typedef int (*exo_coupled_fn)(double *b, double t, const double *obs, const double *applied,
                              double *out);

static void coupled_step(exo_ctl *c, int k, const double *obs, const double *applied,
                         double *u) {
    ((exo_coupled_fn)c->cstep)(c->cbuf, (double)k * c->h, obs, applied, c->nout);
    c->solved = 1;
    c->status = (int)c->nout[EXO_COUT_STATUS];
    c->iterations = (int)c->nout[EXO_COUT_ITERATIONS];
    c->solve_time = c->nout[EXO_COUT_SOLVE_TIME];
    copy3(u, c->nout + EXO_COUT_U);
}

/* An expert's step, the paper's NMPC or the coupled one. */
static void expert_step(exo_ctl *c, int k, const double *obs, const double *applied, double *u) {
    if (c->kind == EXO_CTL_COUPLED)
        coupled_step(c, k, obs, applied, u);
    else
        nmpc_step(c, k, obs, applied, u);
}

static void gather(exo_ctl *c, const double *obs) {
    for (int i = 0; i < c->n_in; ++i) c->x[i] = obs[c->index[i]];
}

static void ctl_step(exo_ctl *c, int k, const double *obs, double *u);

/* PiOnBase.step: the base sees its own last output as the previous T_R; its estimate
 * learns from the torque really applied. */
static void pi_step(exo_ctl *c, int k, const double *obs, double *u) {
    if (c->base != NULL) {
        double own[EXO_OBS_SIZE];
        memcpy(own, obs, sizeof own);
        copy3(own + EXO_OBS_TR_PREV, c->O);
        expert_step(c->base, k, own, obs + EXO_OBS_TR_PREV, c->O);
        c->solved = 1;
        c->status = c->base->status;
        c->iterations = c->base->iterations;
        c->solve_time = c->base->solve_time;
    } else {
        no_solve(c);
    }
    exo_pi_step(c->O, obs + EXO_OBS_TINT, obs + EXO_OBS_TINTD, c->par, c->s, NULL, c->hout);
    copy3(c->parts, c->O);
    copy3(c->parts + 3, c->hout + EXO_HYB_P);
    copy3(c->parts + 6, c->hout + EXO_HYB_I);
    for (int j = 0; j < 3; ++j) {
        double T = c->hout[EXO_HYB_T_R + j];
        if (c->has_rate) { /* numpy's prev + clip(T - prev, -rate, rate) */
            double d = T - c->prev[j];
            if (d < -c->rate) d = -c->rate;
            if (d > c->rate) d = c->rate;
            T = c->prev[j] + d;
        }
        c->prev[j] = T;
        u[j] = T;
    }
}

static void guard_step(exo_ctl *c, int k, const double *obs, double *u) {
    exo_ctl *in = c->inner;
    gather(in, obs);
    if (!exo_guard(c->guard_kind, in->n_in, in->x, c->gpar, c->glimit)) {
        c->firing = 0;
        ctl_step(in, k, obs, u);
        no_solve(c);
        if (c->has_parts) memcpy(c->parts, in->parts, sizeof c->parts);
        return;
    }
    c->fired += 1;
    if (c->fallback != NULL) {
        if (!c->firing) nmpc_cold_start(c->fallback);
        nmpc_step(c->fallback, k, obs, NULL, u);
        c->solved = 1;
        c->status = c->fallback->status;
        c->iterations = c->fallback->iterations;
        c->solve_time = c->fallback->solve_time;
    } else {
        copy3(u, obs + EXO_OBS_TR_PREV);
        no_solve(c);
    }
    c->firing = 1;
    copy3(in->prev, u); /* the learner's move bound starts from what was applied */
    if (c->has_parts) {
        copy3(c->parts, u);
        for (int i = 3; i < 9; ++i) c->parts[i] = 0.0;
    }
}

static void ctl_step(exo_ctl *c, int k, const double *obs, double *u) {
    switch (c->kind) {
    case EXO_CTL_NMPC:
        nmpc_step(c, k, obs, NULL, u);
        break;
    case EXO_CTL_PI:
        pi_step(c, k, obs, u);
        break;
    case EXO_CTL_DNN:
        gather(c, obs);
        exo_mlp_limited(c->sizes, c->n_layers, c->params, c->x, c->y, c->work, c->rate, c->prev);
        copy3(u, c->y);
        no_solve(c);
        break;
    case EXO_CTL_HYBRID:
        gather(c, obs);
        exo_hybrid_step(c->sizes, c->n_layers, c->params, c->x, c->par, c->s, c->prev, c->hout,
                        c->work);
        copy3(u, c->hout + EXO_HYB_T_R);
        copy3(c->parts, c->hout + EXO_HYB_O);
        copy3(c->parts + 3, c->hout + EXO_HYB_P);
        copy3(c->parts + 6, c->hout + EXO_HYB_I);
        no_solve(c);
        break;
    case EXO_CTL_GUARD:
        guard_step(c, k, obs, u);
        break;
    case EXO_CTL_COUPLED:
        coupled_step(c, k, obs, NULL, u);
        break;
    case EXO_CTL_LABELS:
        expert_step(c->expert, k, obs, NULL, c->labels + 3 * k);
        ctl_step(c->inner, k, obs, u);
        c->solved = 1;
        c->status = c->expert->status;
        c->iterations = c->expert->iterations;
        c->solve_time = c->expert->solve_time;
        if (c->has_parts) memcpy(c->parts, c->inner->parts, sizeof c->parts);
        break;
    }
}

/* The world's sensors (the generated world_sense): the sensed (θ_R, θ̇_R, T_int) and
 * the nominal human's T_intd at the sensed angles into obs. */
static void sense(exo_loop *L, int k, const double *xr, const double *tint, double *obs) {
    exo_fn *f = &L->sense;
    double *a_xr = (double *)f->arg[EXO_WS_XR], *a_tint = (double *)f->arg[EXO_WS_TINT];
    memcpy(a_xr, xr, 6 * sizeof(double));
    copy3(a_tint, tint);
    if (L->noise != NULL)
        memcpy((double *)f->arg[EXO_WS_NOISE], L->noise + EXO_WS_NOISE_SIZE * k,
               EXO_WS_NOISE_SIZE * sizeof(double));
    world_sense(f->arg, f->res, f->iw, f->w, 0);
    memcpy((double *)f->arg[EXO_WS_STATE], f->res[EXO_WS_STATE_NEXT], EXO_WS_STATE_SIZE * sizeof(double));
    memcpy(obs, f->res[EXO_WS_SENSED], 9 * sizeof(double));
    copy3(obs + EXO_OBS_TINTD, f->res[EXO_WS_TINTD]);
}

/* Actuator.command: the command the torque loop follows over this step. */
static void command(exo_loop *L, const double *u, double *c) {
    if (L->delay > 0) { /* the queue holds delay commands, oldest first */
        copy3(c, L->queue);
        memmove(L->queue, L->queue + 3, 3 * (size_t)(L->delay - 1) * sizeof(double));
        copy3(L->queue + 3 * (L->delay - 1), u);
    } else {
        copy3(c, u);
    }
    for (int j = 0; j < 3; ++j) {
        if (L->has_limit) {
            if (c[j] < -L->tlim[j]) c[j] = -L->tlim[j];
            if (c[j] > L->tlim[j]) c[j] = L->tlim[j];
        }
        if (L->free_joint[j]) L->applied[j] = c[j];
    }
}

static void put3(double *series, int k, const double *v) {
    if (series != NULL) copy3(series + 3 * k, v);
}

/* Run the loop from the state in the plant function's buffers; returns the number of
 * steps completed (n, or the step at which a joint left its limits or a state turned
 * non-finite: the caller names which). */
int exo_loop_run(exo_loop *L, exo_ctl *c, exo_rec *r) {
    exo_fn *p = &L->plant;
    double *xh = (double *)p->arg[EXO_PS_XH], *xr = (double *)p->arg[EXO_PS_XR];
    double *felt = (double *)p->arg[EXO_PS_TFELT], *a_t0 = (double *)p->arg[EXO_PS_T0];
    double *a_ref = (double *)p->arg[EXO_PS_REF], *a_u = (double *)p->arg[EXO_PS_U];
    const double *xh_next = p->res[EXO_PS_XH_NEXT], *xr_next = p->res[EXO_PS_XR_NEXT];
    const double *felt_next = p->res[EXO_PS_TFELT_NEXT];
    const double dt_call = L->h / L->nc;
    double obs[EXO_OBS_SIZE], u[3], cmd[3];
    double *tint = L->tint, *tintd = L->tintd;
    memset(obs, 0, sizeof obs);
    memcpy(obs + EXO_OBS_BODY, L->consts, 3 * sizeof(double));
    for (int k = 0; k < L->n; ++k) {
        const double t = (double)k * L->h;
        for (int j = 0; j < 3; ++j)
            if (!(L->lo[j] <= xh[j] && xh[j] <= L->hi[j]) ||
                !(L->lo[3 + j] <= xr[j] && xr[j] <= L->hi[3 + j]))
                return k;
        if (L->world) {
            sense(L, k, xr, tint, obs);
            tintd = obs + EXO_OBS_TINTD;
        } else {
            memcpy(obs, xr, 6 * sizeof(double));
            copy3(obs + EXO_OBS_TINT, tint);
            copy3(obs + EXO_OBS_TINTD, tintd);
        }
        double c0 = now();
        ctl_step(c, k, obs, u);
        r->step_time[k] = now() - c0;
        if (c->solved) {
            r->status[k] = (signed char)c->status;
            r->iterations[k] = (short)c->iterations;
            r->solve_time[k] = c->solve_time;
        }
        if (r->O != NULL) {
            put3(r->O, k, c->parts);
            put3(r->P, k, c->parts + 3);
            put3(r->I, k, c->parts + 6);
        }
        put3(r->theta_h, k, xh);
        put3(r->dtheta_h, k, xh + 3);
        put3(r->theta_r, k, xr);
        put3(r->dtheta_r, k, xr + 3);
        put3(r->T_int, k, tint);
        put3(r->T_intd, k, tintd);
        for (int j = 0; j < 3; ++j) {
            /* the true strap force (the observation's is the sensed one in a world) */
            r->F_int[3 * k + j] = (L->world ? tint[j] : obs[EXO_OBS_TINT + j]) / L->lever[j];
            r->F_intd[3 * k + j] = obs[EXO_OBS_TINTD + j] / L->lever[j];
        }
        put3(r->T_R, k, u);
        put3(r->theta_ref, k, L->ref + (size_t)k * L->nc * L->nref);
        if (L->world) {
            put3(r->theta_r_s, k, obs);
            put3(r->dtheta_r_s, k, obs + 3);
            put3(r->T_int_s, k, obs + EXO_OBS_TINT);
            put3(r->T_intd_true, k, L->tintd_true);
            command(L, u, cmd);
            put3(r->T_applied, k, L->applied);
            copy3(a_u, cmd);
        } else {
            copy3(a_u, u);
        }
        for (int ci = 0; ci < L->nc; ++ci) {
            a_t0[0] = t + ci * dt_call;
            memcpy(a_ref, L->ref + ((size_t)k * L->nc + ci) * L->nref, L->nref * sizeof(double));
            if (L->world)
                world_step(p->arg, p->res, p->iw, p->w, 0);
            else
                plant_step(p->arg, p->res, p->iw, p->w, 0);
            if (ci == 0) {
                put3(r->T_H, k, p->res[EXO_PS_T_H]);
                put3(r->d, k, p->res[EXO_PS_D]);
            }
            memcpy(xh, xh_next, 6 * sizeof(double));
            memcpy(xr, xr_next, 6 * sizeof(double));
            copy3(felt, felt_next);
            if (L->world) copy3(L->applied, p->res[EXO_PS_TA_NEXT]);
        }
        copy3(L->tint, p->res[EXO_PS_T_INT]);
        tint = L->tint;
        if (L->world) {
            copy3(L->tintd_true, p->res[EXO_PS_T_INTD]);
        } else {
            copy3(L->tintd, p->res[EXO_PS_T_INTD]);
            tintd = L->tintd;
        }
        copy3(obs + EXO_OBS_TR_PREV, u);
    }
    return L->n;
}

/*
 * The reference at every RK4 stage time of every plant call (exo.sim.simulator's
 * _reference_table with exo.motion.trajectories' SquatTrajectory.phase and _PathTable.evaluate,
 * the reference, in its operations and their order, so the two agree to the last bit):
 * rows of (θ, θ̇, θ̈) at t = i·call + j·half for plant call i < n_calls and point j < npts.
 * bounds = (a, b, c, t_down, t_up), the cycle fractions of the phase; the table holds θ,
 * dθ/ds and d²θ/ds² at `nodes` equally spaced s (row-major, nodes x 3 each).
 */
static void quintic(double x, double *p, double *dp, double *ddp) {
    *p = pow(x, 3.0) * (10 - 15 * x + 6 * (x * x));
    *dp = 30 * (x * x) * ((1 - x) * (1 - x));
    *ddp = 60 * x * (1 - x) * (1 - 2 * x);
}

static void phase(double t, double T, const double *bd, double *s, double *sd, double *sdd) {
    const double a = bd[0], b = bd[1], c = bd[2], t_down = bd[3], t_up = bd[4];
    double tau = fmod(t, T), p, dp, ddp;
    if (tau != 0 && (T < 0) != (tau < 0)) tau += T; /* numpy's mod */
    tau = tau / T;
    *s = *sd = *sdd = 0.0;
    if (tau >= a && tau < b) {
        quintic((tau - a) / t_down, &p, &dp, &ddp);
        *s = p;
        *sd = dp / (t_down * T);
        *sdd = ddp / pow(t_down * T, 2.0);
    } else if (tau >= b && tau < c) {
        *s = 1.0;
    } else if (tau >= c) {
        quintic((tau - c) / t_up, &p, &dp, &ddp);
        *s = 1 - p;
        *sd = -dp / (t_up * T);
        *sdd = -ddp / pow(t_up * T, 2.0);
    }
}

int exo_reference_table(int n_calls, int npts, double call, double half, double T,
                        const double *bounds, int nodes, const double *P, const double *M,
                        const double *A, double *out) {
    const double h = 1.0 / (nodes - 1);
    for (int i = 0; i < n_calls; ++i) {
        for (int j = 0; j < npts; ++j) {
            const double t = (double)i * call + (double)j * half;
            double s, sd, sdd;
            phase(t, T, bounds, &s, &sd, &sdd);
            double sc = s < 0.0 ? 0.0 : s; /* np.clip(s, 0, 1) */
            if (sc > 1.0) sc = 1.0;
            long k = (long)(sc / h);
            if (k > nodes - 2) k = nodes - 2;
            const double u = (sc - (double)k * h) / h;
            const double u2 = u * u, u3 = u * u * u;
            const double u4 = u3 * u, u5 = u3 * u2;
            const double H[6] = {1 - 10 * u3 + 15 * u4 - 6 * u5, u - 6 * u3 + 8 * u4 - 3 * u5,
                                 0.5 * u2 - 1.5 * u3 + 1.5 * u4 - 0.5 * u5,
                                 0.5 * u3 - u4 + 0.5 * u5, -4 * u3 + 7 * u4 - 3 * u5,
                                 10 * u3 - 15 * u4 + 6 * u5};
            const double dH[6] = {-30 * u2 + 60 * u3 - 30 * u4, 1 - 18 * u2 + 32 * u3 - 15 * u4,
                                  u - 4.5 * u2 + 6 * u3 - 2.5 * u4, 1.5 * u2 - 4 * u3 + 2.5 * u4,
                                  -12 * u2 + 28 * u3 - 15 * u4, 30 * u2 - 60 * u3 + 30 * u4};
            const double ddH[6] = {-60 * u + 180 * u2 - 120 * u3, -36 * u + 96 * u2 - 60 * u3,
                                   1 - 9 * u + 18 * u2 - 10 * u3, 3 * u - 12 * u2 + 10 * u3,
                                   -24 * u + 84 * u2 - 60 * u3, 60 * u - 180 * u2 + 120 * u3};
            double *row = out + ((size_t)i * npts + j) * 9;
            for (int q = 0; q < 3; ++q) {
                const double coef[6] = {P[3 * k + q], M[3 * k + q] * h, A[3 * k + q] * h * h,
                                        A[3 * (k + 1) + q] * h * h, M[3 * (k + 1) + q] * h,
                                        P[3 * (k + 1) + q]};
                double th = 0.0, d1 = 0.0, d2 = 0.0; /* Python's sum starts at 0 */
                for (int m = 0; m < 6; ++m) {
                    th = th + H[m] * coef[m];
                    d1 = d1 + dH[m] * coef[m];
                    d2 = d2 + ddH[m] * coef[m];
                }
                d1 = d1 / h;
                d2 = d2 / (h * h);
                row[q] = th;
                row[3 + q] = d1 * sd;
                row[6 + q] = d2 * (sd * sd) + d1 * sdd;
            }
        }
    }
    return 0;
}
