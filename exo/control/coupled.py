"""An interaction-aware NMPC (``coupled``): the robot, the straps, the person's motion and
the actuator in one prediction, and the interaction torque's error as its cost.

The paper's expert (SPEC §5) predicts the robot alone with ``T_int`` held at its measured
value and tracks the admittance target of Eqs. 8–9; the force loop closes through the
straps and the person, outside its model, over a horizon (3 steps, 6 ms) shorter than the
actuator it drives (docs/world.md).  This controller predicts the torque it causes:

* **robot** (Eq. 1, nominal parameters) under the applied torque, the predicted strap
  torque and a disturbance estimate ``d̂`` (the offset-free NMPC's, on this model);
* **straps** (SPEC §4, nominal stiffness and damping): ``T_int = K_s (θ_h − θ_R) + B_s
  (θ̇_h − θ̇_R)`` at every RK4 stage;
* **person** as a motion source, ``θ_h(t) = θ̂_h + θ̇̂_h t + ½ θ̈̂_h t²`` over the horizon: the
  person's brain (SPEC §4) tracks its own reference and cancels the interaction torque it
  feels (after a 2 ms sensing lag), so the person's motion does not answer the robot's
  torque within a horizon; the state comes from an observer (below);
* **actuator** at its nominal values (``world.actuation``): the commands already in the
  delay line and the first-order lag as a state (step ``j`` applies the lag's mean over
  the step, as ``nmpc.actuator_model: lag+delay``).

The cost over the steps the moves can reach (those after the delay) is

    J = Σ_j ‖w_f ∘ (T_int,j − T_intd(θ_R,j))‖² + r_m Σ_i ‖Δu_i‖²,   T_intd = −G_e(θ_R)

(the paper's desired torque at the *predicted* robot angles, with the controllers' nominal
person), ``|Δu| ≤ nmpc.du_max`` per step on the command, ``coupled.moves`` moves then held.
The horizon is set in seconds (``coupled.horizon``) and becomes ``round(horizon / h)``
steps at each control step ``h``.  It is solved by the same Gauss–Newton SQP as the paper's
expert (:func:`exo.nmpc.gauss_newton`), on a generated residual and Jacobian (compiled when a
C compiler is there).

**Observers.** The robot measures its angles and the cuff torque; the strap's deflection
tells the person's state: ``y = T_int + K_s θ_R + B_s θ̇_R = K_s θ_h + B_s θ̇_h`` per joint.
Where the sensor's velocity is the state's (the ideal world), a steady-state Kalman filter
of ``(θ_h, θ̇_h, θ̈_h)`` driven by white jerk (``coupled.human_jerk``) reads the person from
``y`` (:class:`HumanObserver`), and ``d̂`` learns from the model's one-step error as the
offset-free NMPC's does.  Where the velocity is a difference of a quantised encoder angle
(``world.sensing.velocity: difference``), that difference, through the straps' damping, is
N·m of noise on the predicted T_int, so the robot, its disturbance and the person are
estimated together from the encoder angle and the cuff torque alone, by an extended
Kalman filter on the model's own step (:class:`JointObserver`).  The person is observable
exactly when ``K_s > 0`` (the observability matrix of the triple integrator with output
``(K_s, B_s, 0)`` is triangular with ``K_s`` on its diagonal), so a config without straps is
refused before any run.
"""

from __future__ import annotations

from functools import cache
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from exo.registry import BuildInputs, ControllerSpec, register
from exo.section import PosFloat, Strict

PosVec3 = tuple[PosFloat, PosFloat, PosFloat]


class CoupledSection(Strict):
    """The interaction-aware NMPC (``coupled``); its move bound is ``nmpc.du_max`` and its
    disturbance estimate ``nmpc.disturbance_observer``'s settings."""

    horizon: Annotated[float, Field(gt=0, le=0.5)] = 0.04
    """Prediction horizon, s (``round(horizon / h)`` steps at a control step ``h``; it must
    reach past the loop delay)."""
    moves: Annotated[int, Field(ge=1, le=10)] = 3
    """Input moves over the horizon (the first ``moves`` steps after the delay; the command
    is held after them)."""
    force_weight: PosVec3 = (1.0, 1.0, 1.0)
    """w_f: weight on T_int − T_intd per predicted step, 1/(N·m)."""
    move_weight: Annotated[float, Field(ge=0)] = 0.01
    """r_m: weight on each move's square, 1/(N·m)²."""
    human_jerk: PosFloat = 2000.0
    """Spectral density of the person's jerk in the human observer's model, rad²/s⁵ (larger:
    a faster, noisier estimate)."""
    torque_noise: PosFloat = 0.5
    """σ of the strap-deflection measurement ``y`` the human observer assumes, N·m."""
    velocity: Literal["auto", "sensor", "observer"] = "auto"
    """The robot's velocity the prediction starts from: the sensor's, or the robot
    observer's (its own one-step model corrected by the encoder angle; module doc);
    ``auto``: the observer when the world's velocity is an encoder difference
    (``world.sensing.velocity``), the sensor's otherwise."""
    robot_accel: PosFloat = 1.0
    """Spectral density of the robot's unmodelled acceleration in the joint observer
    (:class:`JointObserver`), rad²/s³ (larger: trusts the encoder more than the model)."""
    disturbance_drift: PosFloat = 100.0
    """Spectral density of the disturbance's drift in the joint observer, (N·m)²/s
    (larger: a faster disturbance estimate)."""
    substeps: Annotated[int, Field(ge=1, le=20)] = 2
    """Integration steps per control step in the prediction (:func:`imex_step`)."""
    max_iter: Annotated[int, Field(ge=1, le=200)] = 10
    """Gauss–Newton iterations per control step (reaching it is flagged per solve)."""
    tol: PosFloat = 1e-4
    """The iteration stops when the largest move changes by less, N·m.  The second
    Gauss–Newton step is already this small: 1e-8 instead costs a third residual and
    Jacobian per step and moves T_R by < 1e-8 N·m (docs/controllers.md)."""


MAX_STEPS = 200
"""The longest horizon in control steps (the generated prediction grows with it)."""


def horizon_steps(section: CoupledSection, control_step: float) -> int:
    return max(1, round(section.horizon / control_step))


def config_problem(cfg, control_steps) -> str | None:
    """Why ``cfg`` cannot run the coupled NMPC at any of ``control_steps`` (one line), or
    None: a horizon that does not reach past the loop delay, one beyond
    :data:`MAX_STEPS`, straps without stiffness (the human observer is blind)."""
    sec = cfg.coupled
    stiff = np.asarray(cfg.straps.stiffness, float)
    if np.any(stiff <= 0):
        return ("coupled: straps.stiffness must be > 0 on every joint: the human observer reads "
                "the person from the straps' deflection")
    delay = 0 if cfg.world is None else cfg.world.actuation.delay_steps
    for h in sorted(set(control_steps)):
        P = horizon_steps(sec, h)
        if P > MAX_STEPS:
            return (f"coupled.horizon: {sec.horizon} s is {P} steps at {h * 1e3:g} ms, beyond "
                    f"{MAX_STEPS}")
        if P < delay + sec.moves:
            return (f"coupled.horizon: {sec.horizon} s is {P} steps at {h * 1e3:g} ms, shorter "
                    f"than the loop delay ({delay}) plus coupled.moves ({sec.moves})")
    return None


# -- the prediction (CasADi) ----------------------------------------------------------------

def _human_at(hum, t):
    """The person's ``(θ_h, θ̇_h)`` at ``t`` from ``hum = (θ, θ̇, θ̈)`` now, acceleration held."""
    th, v, a = hum[0:3], hum[3:6], hum[6:9]
    return th + v * t + 0.5 * a * t * t, v + a * t


def strap_torque(x, hum, t, strap):
    """``T_int = K_s (θ_h(t) − θ_R) + B_s (θ̇_h(t) − θ̇_R)`` for the robot state ``x``."""
    th, v = _human_at(hum, t)
    return strap[0:3] * (th - x[0:3]) + strap[3:6] * (v - x[3:6])


def imex_step(x, tau, hum, t0, pr, strap, hs):
    """One step of ``hs`` of the robot on its straps: the straps' linear, stiff part
    implicit (trapezoidal), the rest (the applied torque ``tau``, gravity, Coriolis; the
    mass matrix at the step's start) explicit:

        (M + hs² K/4 + hs B/2) θ̇⁺ = M θ̇ + hs [τ − C θ̇ − G + K (θ_h(½) − θ − hs θ̇/4)
                                            + B (θ̇_h(½) − θ̇/2)],   θ⁺ = θ + hs (θ̇ + θ̇⁺)/2,

    with the person's motion at the step's middle.  The strap damping on the robot's
    lightest link is a mode of ~0.2 ms (``B/M``; ~5,500 1/s on a 1.45 m body), which an
    explicit RK4 at the 2 ms control step does not survive; this step is A-stable on it
    and second order on the straps' part."""
    import casadi as ca

    from exo.model import chain_functions

    cf = chain_functions()
    th, v = x[0:3], x[3:6]
    K, B = ca.diag(strap[0:3]), ca.diag(strap[3:6])
    thh, vh = _human_at(hum, t0 + hs / 2)
    Mm = cf.M(th, pr)
    rhs = Mm @ v + hs * (tau - cf.C(th, v, pr) @ v - cf.G(th, pr)
                         + K @ (thh - th - hs * v / 4) + B @ (vh - v / 2))
    v1 = ca.solve(Mm + hs * hs / 4 * K + hs / 2 * B, rhs)
    return ca.vertcat(th + hs * (v + v1) / 2, v1)


@cache
def _step_function(n: int, substeps: int):
    """``coupled_step(x, dx, tau, dtau, hum, t0, pr, strap, h) -> (x⁺, dx⁺)``: one control
    step ``h`` of the robot (``substeps`` :func:`imex_step` s) under ``tau``, with its
    tangents ``dx`` (6 × n) along the directions in which ``tau`` moves by ``dtau``
    (3 × n)."""
    import casadi as ca

    x, tau, hum, t0 = ca.SX.sym("x", 6), ca.SX.sym("tau", 3), ca.SX.sym("hum", 9), ca.SX.sym("t0")
    dx, dtau = ca.SX.sym("dx", 6, n), ca.SX.sym("dtau", 3, n)
    pr, strap, h = ca.SX.sym("pr", 12), ca.SX.sym("strap", 6), ca.SX.sym("h")
    hs = h / substeps
    y = x
    for i in range(substeps):
        y = imex_step(y, tau, hum, t0 + i * hs, pr, strap, hs)
    dy = ca.jacobian(y, x) @ dx + ca.jacobian(y, tau) @ dtau
    return ca.Function(f"coupled_step_{n}_{substeps}", [x, dx, tau, dtau, hum, t0, pr, strap, h],
                       ca.cse([y, dy]),
                       ["x", "dx", "tau", "dtau", "hum", "t0", "pr", "strap", "h"],
                       ["x_next", "dx_next"])


@cache
def _row_function(n: int):
    """``coupled_row(x, dx, hum, t, ph, strap, wf) -> (row, drow)``: ``w_f ∘ (T_int −
    T_intd(θ_R))`` at the robot state ``x`` and time ``t``, and its tangents along ``dx``."""
    import casadi as ca

    from exo.dynamics import desired_interaction_torque

    x, dx, hum, t = ca.SX.sym("x", 6), ca.SX.sym("dx", 6, n), ca.SX.sym("hum", 9), ca.SX.sym("t")
    ph, strap, wf = ca.SX.sym("ph", 12), ca.SX.sym("strap", 6), ca.SX.sym("wf", 3)
    err = strap_torque(x, hum, t, strap) - desired_interaction_torque(x[0:3], ph)
    row = wf * err
    drow = ca.diag(wf) @ ca.jacobian(err, x) @ dx
    return ca.Function(f"coupled_row_{n}", [x, dx, hum, t, ph, strap, wf], ca.cse([row, drow]),
                       ["x", "dx", "hum", "t", "ph", "strap", "wf"], ["row", "drow"])


def _scale_rows(v, m):
    """``diag(v) @ m`` for a 3-vector ``v`` (MX)."""
    import casadi as ca

    return ca.repmat(v, 1, m.shape[1]) * m


@cache
def build_coupled_functions(M: int, P: int, d: int, substeps: int):
    """``(coupled_rj, coupled_step)``: the residual ``r`` of the cost (module doc) and its
    Jacobian ``∂r/∂z``, and the one-step robot model the disturbance estimate learns from
    (``xpred``, ``G = ∂xpred/∂d`` and ``F = ∂xpred/∂(x, d, hum)``, the person's motion in
    it as in the prediction).

    Steps ``j < d`` apply the known means ``pre`` (the delay line's,
    :meth:`exo.world.ActuatorModel.through_delay`); after them the moves ``z`` act through
    the lag from ``ta`` (``lag = (e, β)``; zeros: none).  The prediction is a graph of
    calls to one generated RK4 step with tangents (:func:`_step_function`) and one cost row
    (:func:`_row_function`), so its C stays small at any horizon."""
    import casadi as ca

    n = 3 * M
    step, row = _step_function(n, substeps), _row_function(n)
    z = ca.MX.sym("z", n)
    x0, hum, ta, uprev, dh = (ca.MX.sym(nm, k) for nm, k in
                              (("x0", 6), ("hum", 9), ("ta", 3), ("uprev", 3), ("dh", 3)))
    pre = ca.MX.sym("pre", 3 * max(d, 1))
    pr, ph, strap, lag = (ca.MX.sym(nm, k) for nm, k in (("pr", 12), ("ph", 12), ("strap", 6),
                                                         ("lag", 6)))
    h, wf, rm = ca.MX.sym("h"), ca.MX.sym("wf", 3), ca.MX.sym("rm")
    e, beta = lag[0:3], lag[3:6]
    x, dx, t = x0, ca.MX(6, n), 0.0
    u, du, lagged, dta = uprev, ca.MX(3, n), ta, ca.MX(3, n)
    rows, drows = [], []
    for j in range(P):
        if j < d:
            tau, dtau = pre[3 * j:3 * j + 3] + dh, ca.MX(3, n)
        else:
            i = j - d
            if i < M:
                u = u + z[3 * i:3 * i + 3]
                du = du + ca.horzcat(*[ca.MX.eye(3) if k == i else ca.MX(3, 3) for k in range(M)])
            tau = u + (lagged - u) * beta + dh
            dtau = _scale_rows(1 - beta, du) + _scale_rows(beta, dta)
            lagged = u + (lagged - u) * e
            dta = _scale_rows(1 - e, du) + _scale_rows(e, dta)
        x, dx = step(x, dx, tau, dtau, hum, t, pr, strap, h)
        t = t + h
        if j >= d:
            r_j, dr_j = row(x, dx, hum, t, ph, strap, wf)
            rows.append(r_j)
            drows.append(dr_j)
    r = ca.vertcat(*rows, rm * z)
    J = ca.vertcat(*drows, rm * ca.MX.eye(n))
    names = ["z", "x0", "hum", "pre", "ta", "uprev", "dh", "pr", "ph", "strap", "lag", "h",
             "wf", "rm"]
    rj = ca.Function(f"coupled_rj_{M}_{P}_{d}_{substeps}", [z, x0, hum, pre, ta, uprev, dh, pr, ph, strap,
                                                 lag, h, wf, rm], [r, ca.densify(J)],
                     names, ["r", "J"])
    # the disturbance's one-step model: the last step, from its recorded state and person
    xs, hs, applied = ca.SX.sym("x0", 6), ca.SX.sym("hum", 9), ca.SX.sym("applied", 3)
    dhs, prs, straps, hh = ca.SX.sym("dh", 3), ca.SX.sym("pr", 12), ca.SX.sym("strap", 6), ca.SX.sym("h")
    x1 = xs
    for i in range(substeps):
        x1 = imex_step(x1, applied + dhs, hs, i * hh / substeps, prs, straps, hh / substeps)
    G = ca.jacobian(x1, dhs)
    F = ca.horzcat(ca.jacobian(x1, xs), G, ca.jacobian(x1, hs))  # ∂x⁺/∂(x, d, hum)
    model = ca.Function(f"coupled_model_{substeps}", [xs, hs, applied, dhs, prs, straps, hh],
                        ca.cse([x1, ca.densify(G), ca.densify(F)]),
                        ["x0", "hum", "applied", "dh", "pr", "strap", "h"], ["xpred", "G", "F"])
    return rj, model


# -- the human observer -----------------------------------------------------------------

def human_filter(K: float, B: float, h: float, jerk: float, noise: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(F, Hm, L)``: the discrete triple integrator ``(θ, θ̇, θ̈)`` at step ``h``, its output
    row ``(K, B, 0)`` and the steady-state Kalman gain for white jerk of spectral density
    ``jerk`` and output noise ``σ = noise`` (SciPy's discrete Riccati solver)."""
    from scipy.linalg import solve_discrete_are

    F = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    Q = jerk * np.array([[h**5 / 20, h**4 / 8, h**3 / 6], [h**4 / 8, h**3 / 3, h**2 / 2],
                         [h**3 / 6, h**2 / 2, h]])
    Hm = np.array([[K, B, 0.0]])
    R = np.array([[noise**2]])
    S = solve_discrete_are(F.T, Hm.T, Q, R)  # the prior covariance
    L = S @ Hm.T / (Hm @ S @ Hm.T + R)[0, 0]
    return F, Hm[0], L[:, 0]


def jerk_noise(h: float, jerk: float) -> np.ndarray:
    """The process noise of a triple integrator ``(θ, θ̇, θ̈)`` over ``h`` under white jerk
    of spectral density ``jerk``."""
    return jerk * np.array([[h**5 / 20, h**4 / 8, h**3 / 6], [h**4 / 8, h**3 / 3, h**2 / 2],
                            [h**3 / 6, h**2 / 2, h]])


class JointObserver:
    """The robot and the person together, ``s = (θ_R, θ̇_R, d, θ_h, θ̇_h, θ̈_h)`` (18), from the
    encoders and the cuff torque: an extended Kalman filter on the model's own step
    (the robot on its straps under the torque the joints got plus ``d``; the person a
    triple integrator driven by white jerk).  Its measurements are the encoder angle
    (``σ = resolution / √12``) and ``T_int = K_s (θ_h − θ_R) + B_s (θ̇_h − θ̇_R)``
    (``σ = torque_noise``); the sensor's velocity, a difference of the quantised angle, is
    never read.  Process noise: white acceleration ``accel`` on the robot's velocities, a
    drifting disturbance ``drift`` and the person's jerk."""

    def __init__(self, strap, h: float, accel: float, drift: float, jerk: float,
                 resolution: float, torque_noise: float):
        K, B = np.diag(strap[0:3]), np.diag(strap[3:6])
        self.H = np.zeros((6, 18))
        self.H[0:3, 0:3] = np.eye(3)
        self.H[3:6, 0:3], self.H[3:6, 3:6] = -K, -B
        self.H[3:6, 9:12], self.H[3:6, 12:15] = K, B
        self.Q = np.zeros((18, 18))
        self.Q[3:6, 3:6] = np.eye(3) * accel * h
        self.Q[6:9, 6:9] = np.eye(3) * drift * h
        J = jerk_noise(h, jerk)
        for i in range(3):
            idx = [9 + i, 12 + i, 15 + i]
            self.Q[np.ix_(idx, idx)] = J
        self.R = np.diag([max(resolution, 1e-9) ** 2 / 12] * 3 + [torque_noise**2] * 3)
        self.Fh = np.eye(9)  # the person's triple integrator over h
        for i in range(3):
            self.Fh[i, 3 + i], self.Fh[i, 6 + i], self.Fh[3 + i, 6 + i] = h, h * h / 2, h
        self.s = np.zeros(18)
        self.P = np.zeros((18, 18))
        self.started = False

    def reset(self) -> None:
        self.started = False

    def start(self, theta, dtheta, tint, strap) -> None:
        """The first reading: the person moves with the robot, the straps hold ``T_int``."""
        self.s[:] = 0.0
        self.s[0:3], self.s[3:6] = theta, dtheta
        self.s[9:12] = theta + tint / strap[0:3]
        self.s[12:15] = dtheta
        self.P = np.diag([1e-8] * 3 + [1e-2] * 3 + [25.0] * 3 + [1e-6] * 3 + [1e-2] * 3
                         + [1.0] * 3)
        self.started = True

    def update(self, xpred: np.ndarray, F: np.ndarray, theta: np.ndarray, tint: np.ndarray
               ) -> np.ndarray:
        """The estimate after the model's step (``xpred``, ``F = ∂xpred/∂(x, d, hum)``) and
        the readings ``(θ_R, T_int)``."""
        s = self.s
        Phi = np.eye(18)
        Phi[0:6, :] = F
        Phi[9:18, 9:18] = self.Fh
        prior = np.concatenate([xpred, s[6:9], self.Fh @ s[9:18]])
        P = Phi @ self.P @ Phi.T + self.Q
        HP = self.H @ P
        S = HP @ self.H.T + self.R
        Kg = np.linalg.solve(S, HP).T
        innov = np.concatenate([theta, tint]) - self.H @ prior
        self.s = prior + Kg @ innov
        # Joseph's form, symmetrised: P − K H P loses positive definiteness over a run
        # whose entries span 1e-8 (the angle) to 25 (the disturbance)
        A = np.eye(18) - Kg @ self.H
        P = A @ P @ A.T + Kg @ self.R @ Kg.T
        self.P = 0.5 * (P + P.T)
        return self.s


class HumanObserver:
    """The person's ``(θ_h, θ̇_h, θ̈_h)`` per joint from the robot's encoders and the cuff
    torque (module doc)."""

    def __init__(self, strap: np.ndarray, h: float, jerk: float, noise: float):
        self.strap = np.asarray(strap, float)
        self.filters = [human_filter(self.strap[i], self.strap[3 + i], h, jerk, noise)
                        for i in range(3)]
        self.s = np.zeros((3, 3))  # per joint (θ, θ̇, θ̈)
        self.started = False

    def reset(self) -> None:
        self.started = False

    def update(self, theta, dtheta, tint) -> np.ndarray:
        """The estimate after the measurement ``(θ_R, θ̇_R, T_int)``, as ``(θ, θ̇, θ̈)`` (9)."""
        K, B = self.strap[0:3], self.strap[3:6]
        y = tint + K * theta + B * dtheta
        if not self.started:  # the first reading: the person moves with the robot
            self.s[:, 1] = dtheta
            self.s[:, 0] = (y - B * dtheta) / K
            self.s[:, 2] = 0.0
            self.started = True
        else:
            for i, (F, Hm, L) in enumerate(self.filters):
                prior = F @ self.s[i]
                self.s[i] = prior + L * (y[i] - Hm @ prior)
        return self.s.T.reshape(-1).copy()


# -- the controller ---------------------------------------------------------------------

class CoupledController:
    """The interaction-aware NMPC behind the controller interface (module doc)."""

    name = "coupled"
    kernels = None  # no loop kernels of its own (its library is its own: _calls)
    last_parts = None
    learns_applied = True  # NMPC + PI hands it the torque the robot really got
    use_c = True
    """Step by ``csrc/coupled.c`` where it is compiled (False: the Python reference, which
    the tests compare it with)."""

    def __init__(self, section: CoupledSection, du_max: float, observer, world):
        self.section = section
        self.du_max = du_max
        self.observer_cfg = observer  # nmpc.disturbance_observer (None: no d̂)
        self.world = world  # the config's world section (None: the ideal world)
        self.last_solve = None
        self._key = None

    def reset(self, case) -> None:
        from exo.world import ActuatorModel, lag_coefficients, nominal_value

        sec, h = self.section, case.control_step
        w = self.world
        d = 0 if w is None else w.actuation.delay_steps
        P = horizon_steps(sec, h)
        if P < d + sec.moves or P > MAX_STEPS:
            raise ValueError(f"coupled: {P} steps at {h} s against a delay of {d} and "
                             f"{sec.moves} moves")
        self.M, self.P, self.d, self.h = sec.moves, P, d, h
        lag = np.zeros(6)
        self.actuator = None
        if w is not None:
            e, beta = lag_coefficients(nominal_value(w.actuation.lag), h)
            lag = np.concatenate([e, beta])
            lim = w.actuation.torque_limit
            self.actuator = ActuatorModel(e, beta, d, None if lim is None else np.asarray(lim))
        rj, step, self._qp, self._cstep = _calls(self.M, self.P, self.d, sec.substeps)
        self._rj, self._step = rj, step
        a = rj.arg
        a["pr"][:], a["ph"][:] = case.robot.vector(), case.model_human.vector()
        a["strap"][:] = case.strap
        a["lag"][:], a["h"][:] = lag, h
        a["wf"][:], a["rm"][:] = sec.force_weight, np.sqrt(sec.move_weight)
        s = step.arg
        s["pr"][:], s["strap"][:], s["h"][:] = case.robot.vector(), case.strap, h
        self.human = HumanObserver(case.strap, h, sec.human_jerk, sec.torque_noise)
        self.dhat = np.zeros(3)
        ob = self.observer_cfg
        if ob is not None:
            from exo.observer import masks, step_gain

            self._gain = step_gain(ob, h)
            self._wout, self._jmask = masks(ob)
            self._limit = np.inf if ob.limit is None else ob.limit
        self.joint = None  # the joint observer; None: the sensor's state, d̂ as the NMPC's
        sensing = None if w is None else w.sensing
        by = sec.velocity
        if by == "auto":
            by = "observer" if sensing is not None and sensing.velocity == "difference" else "sensor"
        if by == "observer":
            bits = None if sensing is None else sensing.encoder_bits
            noise = 0.0 if sensing is None else float(np.max(nominal_value(sensing.torque_noise)))
            self.joint = JointObserver(case.strap, h, sec.robot_accel, sec.disturbance_drift,
                                       sec.human_jerk,
                                       0.0 if bits is None else 2 * np.pi / 2**bits,
                                       max(noise, sec.torque_noise))
        self._prev = None  # (x, hum) at the last step, for the disturbance estimate
        self._t_last = None
        self.z = np.zeros(3 * self.M)
        self.last_solve = None
        self._cbuf = None  # the C step's buffer (None: the step in Python)
        if self._cstep is not None and self.use_c:
            self._fill_buffer(case, lag)

    def _fill_buffer(self, case, lag) -> None:
        """The C step's buffer (:func:`exo.layout.coupled_layout`): every constant this
        reset set, the state as after it.  Its state lives there from now on."""
        from exo.layout import CPL_OUT, OBS, coupled_layout

        sec = self.section
        lay = coupled_layout(self.M, self.d)
        buf, out = lay.zeros(), CPL_OUT.zeros()
        v = lay.views(buf)
        v["h"][:], v["du_max"][:], v["tol"][:] = self.h, self.du_max, sec.tol
        v["max_iter"][:] = sec.max_iter
        v["joint"][:], v["est"][:] = self.joint is not None, self.observer_cfg is not None
        v["limit"][:] = np.inf
        if self.observer_cfg is not None:
            v["gain"][:], v["wout"][:], v["jmask"][:] = self._gain, self._wout, self._jmask
            v["limit"][:] = self._limit
        v["pr"][:], v["ph"][:] = case.robot.vector(), case.model_human.vector()
        v["strap"][:], v["lag"][:] = case.strap, lag
        v["wf"][:], v["rm"][:] = sec.force_weight, np.sqrt(sec.move_weight)
        am = self.actuator
        if am is not None:
            v["am"][:], v["am_e"][:], v["am_beta"][:] = 1.0, am.e, am.beta
            if am.limit is not None:
                v["am_has_limit"][:], v["am_limit"][:] = 1.0, np.broadcast_to(am.limit, 3)
        if self.joint is not None:
            jo = self.joint
            v["Q"][:], v["R"][:], v["Fh"][:] = jo.Q.ravel(), np.diag(jo.R), jo.Fh.ravel()
        for i, (F, Hm, L) in enumerate(self.human.filters):
            v["hF"][9 * i:9 * i + 9], v["hH"][3 * i:3 * i + 3] = F.ravel(), Hm
            v["hL"][3 * i:3 * i + 3] = L
        self._cbuf, self._cout, self._cv = buf, out, v
        self._out = CPL_OUT.views(out)
        self._own_obs = np.zeros(OBS.total)
        self.z = v["z"]  # the moves live in the buffer

    def _model(self, applied) -> tuple[np.ndarray, np.ndarray]:
        """The last step predicted by the model (from the state and person recorded then,
        under the mean torque ``applied`` over it and ``d̂``): ``(x̂⁻, G = ∂x̂⁻/∂d̂)``."""
        s = self._step
        s.arg["x0"][:], s.arg["hum"][:] = self._prev
        s.arg["applied"][:], s.arg["dh"][:] = applied, self.dhat
        s()
        return s.res["xpred"].copy(), s.res["G"].reshape(3, 6).T.copy()

    def _model_full(self, applied) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_model` with ``∂x̂⁻/∂(x, d, hum)`` (6 × 18)."""
        xpred, _ = self._model(applied)
        return xpred, self._step.res["F"].reshape(18, 6).T.copy()

    def _estimate(self, x, xpred, G) -> None:
        """``d̂`` from the one-step prediction error ``x − x̂⁻`` (the offset-free NMPC's
        update, :mod:`exo.observer`, on this model)."""
        if self.observer_cfg is None:
            return
        Gs = (self._wout[:, None] * G) * self._jmask[None, :]
        A = Gs.T @ Gs + np.diag(1.0 - self._jmask)
        delta = np.linalg.solve(A, Gs.T @ (self._wout * (x - xpred)))
        self.dhat = np.clip(self.dhat + self._gain * delta, -self._limit, self._limit)

    def step(self, obs, applied: np.ndarray | None = None) -> np.ndarray:
        if self._cbuf is not None:
            return self._step_c(obs, applied)
        return self._step_python(obs, applied)

    def _step_c(self, obs, applied) -> np.ndarray:
        """The step by ``csrc/coupled.c`` (the one the compiled loop calls)."""
        from exo.control.base import SolveResult

        vec = self._own_obs
        vec[:] = obs.vector
        app = None if applied is None else np.ascontiguousarray(applied, float)
        self._cstep(self._cbuf, obs.t, vec, app, self._cout)
        r = self._out
        u = r["u"].copy()
        self.last_solve = SolveResult(u=u, status=int(r["status"][0]),
                                      iterations=int(r["iterations"][0]),
                                      solve_time=float(r["solve_time"][0]),
                                      cost=float(r["cost"][0]), z=self.z.copy())
        return u

    def native_node(self, b):
        """Its node in the compiled loop: the C step's address and buffer (None: the step
        runs in Python)."""
        from exo.compiled_loop import ptr

        if self._cbuf is None:
            return None
        c = b.new("coupled")
        c.cstep, c.cbuf, c.nout, c.h = self._cstep.address, ptr(self._cbuf), ptr(self._cout), self.h
        return c

    def _step_python(self, obs, applied) -> np.ndarray:
        """The step in Python: the reference of ``csrc/coupled.c``, and the step where no
        compiler is there."""
        import time

        from exo.control.base import SolveResult
        from exo.nmpc import gauss_newton

        h = self.h
        follows = self._t_last is not None and abs(obs.t - self._t_last - h) < 1e-6 * h
        self._t_last = obs.t
        sent = obs.tr_prev if applied is None else applied
        am = self.actuator
        if am is None:
            got, means, ta = sent, [], sent
        else:
            if follows:
                got = am.advance(sent)
            else:
                am.reset(sent)
                got = sent
            means, ta = am.through_delay()
        x = obs.vector[0:6].copy()
        if self.joint is not None:  # the robot and the person, estimated together
            jo = self.joint
            if follows and self._prev is not None and jo.started:
                xpred, F = self._model_full(got)
                est = jo.update(xpred, F, x[0:3], obs.tint)
                lim = self._limit if self.observer_cfg is not None else np.inf
                est[6:9] = np.clip(est[6:9], -lim, lim)
            else:
                jo.start(x[0:3], x[3:6], obs.tint, self.human.strap)
                est = jo.s
            x, self.dhat, hum = est[0:6].copy(), est[6:9].copy(), est[9:18].copy()
        else:
            if follows and self._prev is not None:
                xpred, G = self._model(got)
                self._estimate(x, xpred, G)
            hum = self.human.update(x[0:3], x[3:6], obs.tint)
        self._prev = (x, hum)
        a = self._rj.arg
        a["x0"][:], a["hum"][:], a["uprev"][:], a["dh"][:] = x, hum, obs.tr_prev, self.dhat
        a["ta"][:] = ta
        if means:
            a["pre"][:] = np.concatenate(means)
        z = self.z
        z[:-3] = z[3:].copy()  # the last solution, one step on
        z[-3:] = 0.0
        t0 = time.perf_counter()
        z, iters, cost, status = gauss_newton(self._eval, z, self.du_max, self.section.tol,
                                              self.section.max_iter, qp=self._qp)
        self.z = z
        u = obs.tr_prev + z[0:3]
        self.last_solve = SolveResult(u=u, status=status, iterations=iters,
                                      solve_time=time.perf_counter() - t0, cost=cost, z=z.copy())
        return u

    def _eval(self, z):
        rj = self._rj
        rj.arg["z"][:] = z
        rj()
        return rj.res["r"].copy(), rj.res["J"].reshape(-1, z.size, order="F").copy()

    def predicted_error(self, z: np.ndarray | None = None) -> np.ndarray:
        """``T_int − T_intd`` the last solve predicted at the end of each step after the
        delay (``P − d`` rows; ``z``: other moves), from the residual's rows."""
        rj = self._rj
        if self._cbuf is not None:  # the last solve's problem, from the C step's buffer
            v = self._cv
            for name in ("x0", "hum", "ta", "uprev"):
                rj.arg[name][:] = v[name]
            rj.arg["dh"][:] = v["dhat"]
            rj.arg["pre"][:] = v["pre"]
        rj.arg["z"][:] = self.z if z is None else z
        rj()
        rows = rj.res["r"][:3 * (self.P - self.d)].reshape(-1, 3)

        return rows / np.asarray(self.section.force_weight)

    def last_estimate(self) -> np.ndarray:
        """The robot's state and the person's ``(θ_h, θ̇_h, θ̈_h)`` the last step's
        prediction started from (15 values)."""
        if self._cbuf is not None:
            return np.concatenate([self._cv["x0"], self._cv["hum"]])
        return np.concatenate(self._prev)

    def set_applied(self, u: np.ndarray) -> None:
        """Nothing to do: the next observation carries the command sent."""

    def run_meta(self) -> dict:
        return {"horizon_steps": self.P}


class CBoxQp:
    """``csrc/boxqp.h``'s box QP through one ctypes call (the signature of
    :func:`exo.nmpc.box_qp`)."""

    def __init__(self, lib):
        import ctypes

        f = lib.exo_box_qp
        f.argtypes = [ctypes.c_int] + [ctypes.c_void_p] * 5
        f.restype = ctypes.c_int
        self._f = f

    def __call__(self, H, g, lb, ub):
        H = np.ascontiguousarray(H, float)  # symmetric: column-major is the same
        g, lb, ub = (np.ascontiguousarray(v, float) for v in (g, lb, ub))
        p = np.zeros(len(g))
        rc = self._f(len(g), H.ctypes.data, g.ctypes.data, lb.ctypes.data, ub.ctypes.data,
                     p.ctypes.data)
        return p if rc > 0 else None


class CStep:
    """``csrc/coupled.c``'s ``exo_coupled_step`` through one ctypes call, and its address for
    the compiled loop's node."""

    def __init__(self, lib):
        import ctypes

        f = lib.exo_coupled_step
        f.argtypes = [ctypes.c_void_p, ctypes.c_double] + [ctypes.c_void_p] * 3
        f.restype = ctypes.c_int
        self._f = f
        self.address = ctypes.cast(f, ctypes.c_void_p).value

    def __call__(self, buf: np.ndarray, t: float, obs: np.ndarray, applied, out: np.ndarray
                 ) -> int:
        return self._f(buf.ctypes.data, t, obs.ctypes.data,
                       None if applied is None else applied.ctypes.data, out.ctypes.data)


def _library_dims(funcs, M: int, P: int, d: int) -> str:
    """``exo_dims.h`` of the coupled library: its functions' names and sizes, the buffer's
    layout (:func:`exo.layout.coupled_layout`), the result's, the observation's."""
    from exo.kernels import work_defines
    from exo.layout import CPL_OUT, LINE_SEARCH, OBS, c_header, coupled_layout

    rj, model = funcs
    lines = [f"#define CPL_RJ {rj.name()}", f"#define CPL_MODEL {model.name()}",
             f"#define CPL_NZ {3 * M}", f"#define CPL_NR {3 * (P - d) + 3 * M}",
             f"#define CPL_D {d}", *work_defines("CPL_RJ", rj), *work_defines("CPL_MD", model)]
    return "\n".join(lines) + "\n" + c_header(coupled_layout(M, d), CPL_OUT, OBS,
                                               constants=LINE_SEARCH)


@cache
def _calls(M: int, P: int, d: int, substeps: int):
    """The compiled calls of :func:`build_coupled_functions`, the C box QP and the C step
    (:class:`CStep`), or without a compiler the interpreted ones, :func:`exo.nmpc.box_qp`
    and None (the step in Python)."""
    from exo.cbuild import CSRC, find_compiler, load_library
    from exo.kernels import CompiledCall, InterpretedCall
    from exo.nmpc import box_qp

    funcs = build_coupled_functions(M, P, d, substeps)
    if find_compiler() is None:
        return (*(InterpretedCall(f) for f in funcs), box_qp, None)
    lib = load_library(list(funcs), "kernels-coupled",
                       tuple(CSRC / f for f in ("boxqp.h", "boxqp.c", "gn.h", "coupled.c")),
                       _library_dims(funcs, M, P, d), fast=True)
    return (*(CompiledCall(f, lib) for f in funcs), CBoxQp(lib), CStep(lib))


def build(inp: BuildInputs) -> CoupledController:
    cfg = inp.cfg
    return CoupledController(inp.section("coupled"), cfg.nmpc.du_max,
                             cfg.nmpc.disturbance_observer, cfg.world)


def build_pi(inp: BuildInputs):
    from exo.controllers import PiOnBase

    cfg = inp.cfg
    return PiOnBase(build(inp), cfg.hybrid, tuple(cfg.straps.lever_arm))


register(ControllerSpec(
    "coupled", "Coupled NMPC", build, section="coupled", section_model=CoupledSection,
    order=80, check=config_problem,
    summary="an NMPC of the robot, straps, person's motion and actuator on T_int - T_intd"))
register(ControllerSpec(
    "coupled+pi", "Coupled NMPC + PI", build_pi, order=90, reads=("coupled",),
    check=config_problem,
    summary="Eq. 10's PI on the coupled NMPC's output"))
