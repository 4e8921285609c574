"""Symbolic builders of everything that is evaluated in the loop (SPEC §3–6).

Each builder is pure: it returns a CasADi ``Function`` and does nothing else, so the same
function is either called through CasADi (interpreted) or generated as C and compiled
(see :mod:`exo.nmpc.kernels`).  Numbers that change between runs (bodies, gains, control step,
disturbance) are *inputs*, not constants, so compiled code depends only on the structure
(number of substeps, horizons) and is built once for every body.

Inputs shared by several functions:

``ph``, ``pr``
    human and robot chain parameters (12 each, :meth:`exo.model.chain.ChainParams.vector`);
``strap``
    ``(K_s, B_s)``, 6 numbers (SPEC §4);
``brain``
    ``(K_p, K_d)`` of the human's feedback linearisation, 6 numbers;
``dist``
    ``N_DIST`` disturbance terms ``(a, ω, φ)``: ``d(t) = Σ a sin(ω t + φ)`` on every joint.
"""

from __future__ import annotations

from functools import cache

import casadi as ca

from exo.model.chain import chain_functions

N_DIST = 4
N_DIST_PARAMS = 3 * N_DIST


def _sym(name: str, n: int) -> ca.SX:
    return ca.SX.sym(name, n)


def disturbance_expr(t, dist):
    d = 0
    for i in range(N_DIST):
        a, w, phi = dist[3 * i], dist[3 * i + 1], dist[3 * i + 2]
        d = d + a * ca.sin(w * t + phi)
    return d


def interaction_torque(xh, xr, strap):
    """``T_int = K_s (θ_h − θ_R) + B_s (θ̇_h − θ̇_R)``; acts on the robot, ``−T_int`` on the human."""
    return strap[0:3] * (xh[0:3] - xr[0:3]) + strap[3:6] * (xh[3:6] - xr[3:6])


def desired_interaction_torque(theta_r, ph):
    """Eqs. 4–7: ``T_intd = −G_e(θ_R)``, the human's gravity torque at the robot's angles."""
    return -chain_functions().G(theta_r, ph)


def brain_torque(xh, ref, tfelt, ph, brain):
    """Human 'brain': ``T_H = M_h (θ̈_ref + K_d ė + K_p e) + C_h θ̇_h + G_h + T̂_int``."""
    q, qd = xh[0:3], xh[3:6]
    e = ref[0:3] - q
    ed = ref[3:6] - qd
    v = ref[6:9] + brain[3:6] * ed + brain[0:3] * e
    # the inverse dynamics in the forward's closed form: the plant's CSE shares their terms
    return chain_functions().inverse(q, qd, v, ph) + tfelt


def _forward(x, tau, p):
    return ca.vertcat(x[3:6], chain_functions().forward(x[0:3], x[3:6], tau, p))


RHS_INPUTS = ("x", "t", "u", "ref", "ph", "pr", "strap", "brain", "tau_s", "dist")
N_STATE = 15  # x = (x_h, x_R, T̂_int)


def coupled_rhs_expr(x, t, u, ref, ph, pr, strap, brain, tau_s, dist):
    """Right-hand side of the coupled plant, an ODE in ``x = (x_h, x_R, T̂_int)`` (15).

    Human: ``M_h θ̈_h + C_h θ̇_h + G_h = T_H − T_int`` with the brain's ``T_H`` from the
    reference at ``t``; robot: ``M_R θ̈_R + C_R θ̇_R + G_R = u + T_int − d(t)``; the felt
    torque ``T̂_int`` follows ``T_int`` through the human's sensing lag,
    ``dT̂/dt = (T_int − T̂) / τ_s`` (a first-order model of the sensing delay ``τ_s``, in
    seconds, so the model is an ODE that does not change with the integrator's step).
    """
    xh, xr, felt = x[0:6], x[6:12], x[12:15]
    tint = interaction_torque(xh, xr, strap)
    T_H = brain_torque(xh, ref, felt, ph, brain)
    d = disturbance_expr(t, dist)
    return ca.vertcat(_forward(xh, T_H - tint, ph), _forward(xr, u + tint - d, pr),
                      (tint - felt) / tau_s)


@cache
def build_coupled_rhs() -> ca.Function:
    """``rhs(x, t, u, ref, ph, pr, strap, brain, tau_s, dist) -> ẋ`` with ``ref`` the
    reference ``(θ, θ̇, θ̈)`` at ``t`` (9); see :func:`coupled_rhs_expr`."""
    x, t, u, ref = _sym("x", N_STATE), _sym("t", 1), _sym("u", 3), _sym("ref", 9)
    ph, pr = _sym("ph", 12), _sym("pr", 12)
    strap, brain, tau_s = _sym("strap", 6), _sym("brain", 6), _sym("tau_s", 1)
    dist = _sym("dist", N_DIST_PARAMS)
    args = [x, t, u, ref, ph, pr, strap, brain, tau_s, dist]
    return ca.Function("coupled_rhs", args,
                       [coupled_rhs_expr(*args)], list(RHS_INPUTS), ["xdot"])


def ref_points(substeps: int) -> int:
    """Reference samples one plant call needs: every RK4 stage time, i.e. the start, the
    midpoint and the end of every substep (``2 · substeps + 1``)."""
    return 2 * substeps + 1


def _rk4_stages(f, x, t, dt, r0, rm, r1):
    """One classical RK4 step of ``ẋ = f(x, t, ref)`` with the reference at the stage
    times ``t``, ``t + dt/2`` and ``t + dt``."""
    k1 = f(x, t, r0)
    k2 = f(x + dt / 2 * k1, t + dt / 2, rm)
    k3 = f(x + dt / 2 * k2, t + dt / 2, rm)
    k4 = f(x + dt * k3, t + dt, r1)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _plant_call(f, xh, xr, tfelt, t0, h, ref, ph, strap, brain, dist, substeps: int) -> list:
    """A plant call's outputs (:data:`PLANT_OUTPUTS`): ``substeps`` RK4 steps of ``ẋ = f(x,
    t, ref)`` over ``[t0, t0 + h]`` from ``(xh, xr, tfelt)``, the human torque and the
    disturbance at ``t0``, the interaction torques at the end."""
    dt = h / substeps
    x = ca.vertcat(xh, xr, tfelt)
    for i in range(substeps):
        r0, rm, r1 = (ref[9 * j:9 * j + 9] for j in (2 * i, 2 * i + 1, 2 * i + 2))
        x = _rk4_stages(f, x, t0 + i * dt, dt, r0, rm, r1)
    xh1, xr1, felt1 = x[0:6], x[6:12], x[12:15]
    T_H0 = brain_torque(xh, ref[0:9], tfelt, ph, brain)
    return [xh1, xr1, felt1, T_H0, disturbance_expr(t0, dist) * ca.DM.ones(3),
            interaction_torque(xh1, xr1, strap), desired_interaction_torque(xr1[0:3], ph)]


PLANT_INPUTS = ("xh", "xr", "tfelt", "t0", "h", "ref", "u", "ph", "pr", "strap", "brain",
                "tau_s", "dist")
PLANT_OUTPUTS = ("xh_next", "xr_next", "tfelt_next", "T_H", "d", "T_int", "T_intd")


@cache
def build_plant_step(substeps: int) -> ca.Function:
    """One plant call: ``substeps`` classical RK4 steps of the coupled ODE, ZOH on ``u``.

    ``plant_step(xh, xr, tfelt, t0, h, ref, u, ph, pr, strap, brain, tau_s, dist)`` →
    ``(xh⁺, xr⁺, tfelt⁺, T_H, d, T_int⁺, T_intd⁺)`` over ``[t0, t0 + h]``, where ``ref``
    holds ``(θ_ref, θ̇_ref, θ̈_ref)`` at the ``2 · substeps + 1`` stage times
    ``t0 + j h / (2 substeps)``, ``tfelt`` is the felt interaction torque ``T̂_int`` (a
    state of the ODE, :func:`coupled_rhs_expr`), ``T_H`` and ``d`` are the human torque and
    the disturbance at ``t0`` and ``T_int⁺, T_intd⁺`` the interaction torques at the end
    (the next observation).  How many calls a control step takes is chosen per case from
    the plant's fastest mode (:mod:`exo.evaluate.stability`), so the step never depends on a body.
    """
    xh, xr, tfelt = _sym("xh", 6), _sym("xr", 6), _sym("tfelt", 3)
    t0, h = _sym("t0", 1), _sym("h", 1)
    ref = _sym("ref", 9 * ref_points(substeps))
    u = _sym("u", 3)
    ph, pr = _sym("ph", 12), _sym("pr", 12)
    strap, brain, tau_s = _sym("strap", 6), _sym("brain", 6), _sym("tau_s", 1)
    dist = _sym("dist", N_DIST_PARAMS)

    def f(xx, tt, rr):
        return coupled_rhs_expr(xx, tt, u, rr, ph, pr, strap, brain, tau_s, dist)

    outs = ca.cse(_plant_call(f, xh, xr, tfelt, t0, h, ref, ph, strap, brain, dist, substeps))
    return ca.Function("plant_step", [xh, xr, tfelt, t0, h, ref, u, ph, pr, strap, brain,
                                      tau_s, dist], outs, list(PLANT_INPUTS), list(PLANT_OUTPUTS))


WORLD_INPUTS = ("xh", "xr", "tfelt", "t0", "h", "ref", "u", "ta0", "rate", "fric", "ph", "pr",
                "strap", "brain", "tau_s", "dist")


def friction_torque(dtheta, fric):
    """Joint friction on the robot, ``b θ̇ + F_c tanh(θ̇ / v_s)`` with ``fric = (b, F_c,
    v_s)`` (7): it opposes the velocity, smoothly through zero."""
    return fric[0:3] * dtheta + fric[3:6] * ca.tanh(dtheta / fric[6])


@cache
def build_world_step(substeps: int) -> ca.Function:
    """One plant call of the world as it is (:mod:`exo.model.world`): :func:`build_plant_step`
    with the robot driven by the *applied* torque, which follows the held command ``u``
    through a first-order lag from ``ta0`` at ``t0``, in closed form at every RK4 stage
    time, ``T(t) = u + (ta0 − u) exp(−rate (t − t0))`` (``rate`` = 1/τ per joint; 0 with
    ``ta0 = u``: no lag), less the joint friction ``fric`` (:func:`friction_torque`).
    Outputs as :func:`build_plant_step`'s, ``T_intd⁺`` the true person's ``−G_e(θ_R)``.
    """
    xh, xr, tfelt = _sym("xh", 6), _sym("xr", 6), _sym("tfelt", 3)
    t0, h = _sym("t0", 1), _sym("h", 1)
    ref = _sym("ref", 9 * ref_points(substeps))
    u, ta0, rate, fric = _sym("u", 3), _sym("ta0", 3), _sym("rate", 3), _sym("fric", 7)
    ph, pr = _sym("ph", 12), _sym("pr", 12)
    strap, brain, tau_s = _sym("strap", 6), _sym("brain", 6), _sym("tau_s", 1)
    dist = _sym("dist", N_DIST_PARAMS)

    def f(xx, tt, rr):
        applied = u + (ta0 - u) * ca.exp(-rate * (tt - t0))
        return coupled_rhs_expr(xx, tt, applied - friction_torque(xx[9:12], fric), rr, ph, pr,
                                strap, brain, tau_s, dist)

    outs = ca.cse([*_plant_call(f, xh, xr, tfelt, t0, h, ref, ph, strap, brain, dist, substeps),
                   u + (ta0 - u) * ca.exp(-rate * h)])
    args = [xh, xr, tfelt, t0, h, ref, u, ta0, rate, fric, ph, pr, strap, brain, tau_s, dist]
    return ca.Function("world_step", args, outs, list(WORLD_INPUTS),
                       [*PLANT_OUTPUTS, "ta_next"])


SENSE_INPUTS = ("xr", "tint", "state", "noise", "quantum", "a_vel", "difference", "a_torque",
                "lever", "bias", "h", "ph")


@cache
def build_world_sense() -> ca.Function:
    """The sensors of :class:`exo.model.world.Sensors` in one call (its compiled twin, tested
    against it): ``world_sense(xr, tint, state, noise, quantum, a_vel, difference, a_torque,
    lever, bias, h, ph) -> (sensed, tintd, state⁺)`` with ``state = (θ_s(k−1), v̂, T̂)``
    (9), ``sensed = (θ_s, θ̇_s, T_int,s)`` (9) and ``tintd`` the T_intd of the human ``ph``
    at the sensed angles.  ``quantum`` 0: exact angles; ``difference`` 0: exact velocity."""
    xr, tint, state, noise = _sym("xr", 6), _sym("tint", 3), _sym("state", 9), _sym("noise", 3)
    q, a_vel, diff, a_t = _sym("quantum", 1), _sym("a_vel", 1), _sym("difference", 1), _sym("a_torque", 1)
    lever, bias, h, ph = _sym("lever", 3), _sym("bias", 3), _sym("h", 1), _sym("ph", 12)
    th = ca.if_else(q > 0, q * ca.floor(xr[0:3] / ca.fmax(q, 1e-300) + 0.5), xr[0:3])
    v_filt = state[3:6] + a_vel * ((th - state[0:3]) / h - state[3:6])
    vel = ca.if_else(diff > 0, v_filt, xr[3:6])
    t_filt = state[6:9] + a_t * (tint / lever - state[6:9])
    sensed = ca.vertcat(th, vel, t_filt + bias + noise)
    nxt = ca.vertcat(th, ca.if_else(diff > 0, v_filt, state[3:6]), t_filt)
    args = [xr, tint, state, noise, q, a_vel, diff, a_t, lever, bias, h, ph]
    return ca.Function("world_sense", args,
                       ca.cse([sensed, desired_interaction_torque(th, ph), nxt]),
                       list(SENSE_INPUTS), ["sensed", "tintd", "state_next"])


HUMAN_INPUTS = ("xh", "t0", "h", "ref", "ph", "brain")
HUMAN_OUTPUTS = ("xh_next", "T_H")


@cache
def build_human_step(substeps: int) -> ca.Function:
    """The human alone (no robot, no straps): ``human_step(xh, t0, h, ref, ph, brain)`` →
    ``(xh⁺, T_H)`` with the same brain, reference layout and RK4 as
    :func:`build_plant_step`."""
    xh, t0, h = _sym("xh", 6), _sym("t0", 1), _sym("h", 1)
    ref, ph, brain = _sym("ref", 9 * ref_points(substeps)), _sym("ph", 12), _sym("brain", 6)
    dt = h / substeps
    zero = ca.DM.zeros(3)

    def f(xx, _t, rr):
        return _forward(xx, brain_torque(xx, rr, zero, ph, brain), ph)

    x = xh
    for i in range(substeps):
        r0, rm, r1 = (ref[9 * j:9 * j + 9] for j in (2 * i, 2 * i + 1, 2 * i + 2))
        x = _rk4_stages(f, x, t0 + i * dt, dt, r0, rm, r1)
    T_H0 = brain_torque(xh, ref[0:9], zero, ph, brain)
    return ca.Function("human_step", [xh, t0, h, ref, ph, brain], ca.cse([x, T_H0]),
                       list(HUMAN_INPUTS), list(HUMAN_OUTPUTS))


@cache
def build_observe() -> ca.Function:
    """``observe(xh, xr, ph, strap) -> (T_int, T_intd)`` at one state."""
    xh, xr, ph, strap = _sym("xh", 6), _sym("xr", 6), _sym("ph", 12), _sym("strap", 6)
    return ca.Function("observe", [xh, xr, ph, strap],
                       [interaction_torque(xh, xr, strap), desired_interaction_torque(xr[0:3], ph)],
                       ["xh", "xr", "ph", "strap"], ["T_int", "T_intd"])
