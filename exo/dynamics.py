"""Symbolic builders of everything that is evaluated in the loop (SPEC §3–6).

Each builder is pure: it returns a CasADi ``Function`` and does nothing else, so the same
function is either called through CasADi (interpreted) or generated as C and compiled
(see :mod:`exo.kernels`).  Numbers that change between runs (bodies, gains, control step,
disturbance) are *inputs*, not constants, so compiled code depends only on the structure
(number of substeps, horizons) and is built once for every body.

Inputs shared by several functions:

``ph``, ``pr``
    human and robot chain parameters (12 each, :meth:`exo.model.ChainParams.vector`);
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

from exo.model import chain_functions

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
    cf = chain_functions()
    M, C, G = cf.M(q, ph), cf.C(q, qd, ph), cf.G(q, ph)
    e = ref[0:3] - q
    ed = ref[3:6] - qd
    v = ref[6:9] + brain[3:6] * ed + brain[0:3] * e
    return M @ v + C @ qd + G + tfelt


def _forward(x, tau, p):
    return ca.vertcat(x[3:6], chain_functions().forward(x[0:3], x[3:6], tau, p))


def _rk4(f, x, dt):
    k1 = f(x, 0.0)
    k2 = f(x + dt / 2 * k1, dt / 2)
    k3 = f(x + dt / 2 * k2, dt / 2)
    k4 = f(x + dt * k3, dt)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


@cache
def build_plant_step(substeps: int) -> ca.Function:
    """One control step of the coupled plant, RK4 with ``substeps`` substeps, ZOH on ``T_R``.

    ``plant_step(xh, xr, tfelt, t0, h, ref, u, ph, pr, strap, brain, dist)`` →
    ``(xh⁺, xr⁺, tfelt⁺, T_H, d, T_int⁺, T_intd⁺)`` where ``ref`` holds
    ``(θ_ref, θ̇_ref, θ̈_ref)`` at the start of every substep (9 × substeps), ``T_H`` and
    ``d`` are the human torque and the disturbance at ``t0``, and ``T_int⁺, T_intd⁺`` are
    the interaction torques at the end of the step (the next observation).  The human's
    torque is recomputed at every substep from the interaction torque it felt one substep
    earlier (``tfelt``).
    """
    xh, xr, tfelt = _sym("xh", 6), _sym("xr", 6), _sym("tfelt", 3)
    t0, h = _sym("t0", 1), _sym("h", 1)
    ref = _sym("ref", 9 * substeps)
    u = _sym("u", 3)
    ph, pr = _sym("ph", 12), _sym("pr", 12)
    strap, brain, dist = _sym("strap", 6), _sym("brain", 6), _sym("dist", N_DIST_PARAMS)
    dt = h / substeps
    x = ca.vertcat(xh, xr)
    felt = tfelt
    th_first = None
    for i in range(substeps):
        ts = t0 + i * dt
        T_H = brain_torque(x[0:6], ref[9 * i:9 * i + 9], felt, ph, brain)
        if th_first is None:
            th_first = T_H
        felt = interaction_torque(x[0:6], x[6:12], strap)

        def f(xx, tau_off, T_H=T_H, ts=ts):
            tint = interaction_torque(xx[0:6], xx[6:12], strap)
            d = disturbance_expr(ts + tau_off, dist)
            return ca.vertcat(_forward(xx[0:6], T_H - tint, ph),
                              _forward(xx[6:12], u + tint - d, pr))

        x = _rk4(f, x, dt)
    xh1, xr1 = x[0:6], x[6:12]
    outs = ca.cse([xh1, xr1, felt, th_first, disturbance_expr(t0, dist) * ca.DM.ones(3),
                   interaction_torque(xh1, xr1, strap), desired_interaction_torque(xr1[0:3], ph)])
    return ca.Function(
        "plant_step",
        [xh, xr, tfelt, t0, h, ref, u, ph, pr, strap, brain, dist],
        outs,
        ["xh", "xr", "tfelt", "t0", "h", "ref", "u", "ph", "pr", "strap", "brain", "dist"],
        ["xh_next", "xr_next", "tfelt_next", "T_H", "d", "T_int", "T_intd"],
    )


@cache
def build_human_step(substeps: int) -> ca.Function:
    """The human alone (no robot, no straps): ``human_step(xh, t0, h, ref, ph, brain)`` →
    ``(xh⁺, T_H)`` with the same brain and integration as :func:`build_plant_step`."""
    xh, t0, h = _sym("xh", 6), _sym("t0", 1), _sym("h", 1)
    ref, ph, brain = _sym("ref", 9 * substeps), _sym("ph", 12), _sym("brain", 6)
    dt = h / substeps
    x = xh
    th_first = None
    zero = ca.DM.zeros(3)
    for i in range(substeps):
        T_H = brain_torque(x, ref[9 * i:9 * i + 9], zero, ph, brain)
        if th_first is None:
            th_first = T_H
        x = _rk4(lambda xx, _o, T_H=T_H: _forward(xx, T_H, ph), x, dt)
    return ca.Function("human_step", [xh, t0, h, ref, ph, brain], ca.cse([x, th_first]),
                       ["xh", "t0", "h", "ref", "ph", "brain"], ["xh_next", "T_H"])


@cache
def build_observe() -> ca.Function:
    """``observe(xh, xr, ph, strap) -> (T_int, T_intd)`` at one state."""
    xh, xr, ph, strap = _sym("xh", 6), _sym("xr", 6), _sym("ph", 12), _sym("strap", 6)
    return ca.Function("observe", [xh, xr, ph, strap],
                       [interaction_torque(xh, xr, strap), desired_interaction_torque(xr[0:3], ph)])
