"""The NMPC problem (SPEC §5), apart from any solver: :class:`NmpcSpec`, the NMPC as a config
sets it (resolved once), and :class:`NmpcProblem`, that NMPC for one robot and control step.

Decision variables are the input moves ``z = (Δu_0, …, Δu_{M−1})`` (3 each), so the
rate bound ``|Δu| ≤ du_max`` is a box and the first move is taken against the previously
applied ``T_R``.  Inputs ``u_j = u_prev + Σ_{i≤j} Δu_i`` for ``j < M`` and ``u_j = u_{M−1}``
after.  The robot (Eq. 1 with ``d = 0``, ``T_int`` held at its measured value) is
predicted by RK4 at the control step ``h``, and Eq. 2 is written as a least-squares cost

.. math:: J = s\\,\\Big[\\sum_{j=1}^{P} (y_d − y_j)ᵀ W (y_d − y_j) + r_2 \\sum_j Δu_jᵀ Δu_j\\Big]
          = \\lVert r(z) \\rVert^2,

with ``W = diag(r1_diag)``, ``y_j = (θ_R, θ̇_R)(k + j | k)`` and ``s`` the cost scale.
The target ``y_d = (θ_R + C1 ΔF, θ̇_R + C2 ΔF)`` with ``ΔF = (T_int − T_intd) / r``
(Eqs. 8–9) is the same at every step of the horizon.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from exo.config.schema import DisturbanceObserver, ExoConfig, Nmpc
from exo.model.chain import ChainParams, chain_functions, forward_tangents
from exo.model.world import lag_coefficients, nominal_value


@dataclass(frozen=True)
class NmpcProblem:
    """Everything that defines one NMPC problem, with no solver attached (the numbers come
    from the config: :meth:`from_config`)."""

    robot: ChainParams
    control_step: float
    prediction_horizon: int
    control_horizon: int
    r1_diag: tuple[float, ...]
    r2: float
    du_max: float
    c1: tuple[float, float, float]
    c2: tuple[float, float, float]
    lever_arm: tuple[float, float, float]
    cost_scale: float
    tol: float
    max_iter: int
    observer: DisturbanceObserver | None = None  # offset-free NMPC (exo.nmpc.observer); None: off
    lag: tuple[float, ...] = (0.0,) * 6  # the torque lag's (e, β) per joint; zeros: none
    delay_steps: int = 0  # control steps between a command and its taking effect
    torque_limit: tuple[float, float, float] | None = None  # the actuator's, N·m

    @classmethod
    def from_config(cls, cfg: ExoConfig, robot: ChainParams, control_step: float) -> NmpcProblem:
        """The problem of ``cfg``'s NMPC for this robot and step (:meth:`NmpcSpec.problem`)."""
        return NmpcSpec.from_config(cfg).problem(robot, control_step)

    @property
    def n_z(self) -> int:
        return 3 * self.control_horizon

    def sqrt_weights(self) -> tuple[np.ndarray, float]:
        """``(√(s·r1_diag), √(s·r2))``: the residual's row scalings."""
        return (np.sqrt(self.cost_scale * np.asarray(self.r1_diag)),
                float(np.sqrt(self.cost_scale * self.r2)))

    def target(self, theta, dtheta, tint, tintd) -> np.ndarray:
        """``y_d`` of Eqs. 8–9 (numpy; the compiled path evaluates the same expression)."""
        dF = (np.asarray(tint) - np.asarray(tintd)) / np.asarray(self.lever_arm)
        return np.concatenate([theta + np.asarray(self.c1) * dF, dtheta + np.asarray(self.c2) * dF])


@dataclass(frozen=True)
class NmpcSpec:
    """The NMPC as a config sets it, resolved once at the stage boundary: its own section,
    the straps' lever arms, what it knows of the actuation (``nmpc.actuator_model``: the
    world's delay and torque limit, and with ``lag+delay`` its nominal lag) and the plant
    substeps its generated functions are built for.  With a robot and a control step it is
    one :class:`NmpcProblem` (:meth:`problem`); the controller holds this, never the
    config."""

    nmpc: Nmpc
    lever_arm: tuple[float, float, float]
    substeps: int
    delay_steps: int = 0
    torque_limit: tuple[float, float, float] | None = None
    nominal_lag: tuple[float, float, float] | None = None  # s per joint; None: not modelled

    @classmethod
    def from_config(cls, cfg: ExoConfig) -> NmpcSpec:
        w, known = cfg.world, cfg.nmpc.actuator_model
        base = (cfg.nmpc, tuple(cfg.straps.lever_arm), cfg.simulation.substeps)
        if w is None or known == "none":
            return cls(*base)
        lim = w.actuation.torque_limit
        lag = (tuple(float(v) for v in nominal_value(w.actuation.lag))
               if known == "lag+delay" else None)
        return cls(*base, w.actuation.delay_steps, None if lim is None else tuple(lim), lag)

    def problem(self, robot: ChainParams, control_step: float) -> NmpcProblem:
        """The problem for this robot at ``control_step`` (the move weight and the lag's
        discrete coefficients depend on the step)."""
        n = self.nmpc
        known = {"delay_steps": self.delay_steps, "torque_limit": self.torque_limit}
        if self.nominal_lag is not None:
            e, beta = lag_coefficients(np.asarray(self.nominal_lag), control_step)
            known["lag"] = tuple(float(v) for v in (*e, *beta))
        return NmpcProblem(
            robot=robot, control_step=control_step, prediction_horizon=n.prediction_horizon,
            control_horizon=n.control_horizon, r1_diag=tuple(n.r1_diag),
            r2=step_r2(n.r2, n.reference_step, control_step), du_max=n.du_max, c1=tuple(n.c1),
            c2=tuple(n.c2), lever_arm=self.lever_arm, cost_scale=n.cost_scale, tol=n.tol,
            max_iter=n.max_iter, observer=n.disturbance_observer, **known)


def step_r2(r2: float, reference_step: float | None, control_step: float) -> float:
    """The move weight at ``control_step``: ``r2 · h / reference_step`` (``r2`` itself when
    ``reference_step`` is None or equals the step, bit for bit)."""
    if reference_step is None or control_step == reference_step:
        return r2
    return r2 * control_step / reference_step


def _inputs(z, uprev, M: int, P: int):
    us, u = [], uprev
    for j in range(P):
        if j < M:
            u = u + z[3 * j:3 * j + 3]
        us.append(u)
    return us


def _applied(z, uprev, M: int, P: int, ta=None, lag=None) -> list:
    """The torque each prediction step applies: ``u_j``, or with a torque lag (``lag =
    (e, β)`` per joint, :func:`exo.model.world.lag_coefficients`; ``ta`` the applied torque at
    the start) the mean of the lagged torque, ``u_j + (ta_j − u_j) β``, the step ending
    at ``ta_{j+1} = u_j + (ta_j − u_j) e``; ``e = β = 0`` is the unlagged prediction to
    the last bit (``u + 0``)."""
    out = []
    for u in _inputs(z, uprev, M, P):
        applied = u
        if lag is not None:
            applied = u + (ta - u) * lag[3:6]
            ta = u + (ta - u) * lag[0:3]
        out.append(applied)
    return out


def predict_expr(z, x0, uprev, tint, h, pr, M: int, P: int, ta=None, lag=None):
    """Predicted robot states ``x(k+1..k+P)`` (6 each) under the moves ``z`` (the torques
    of :func:`_applied`, ``T_int`` added)."""
    fwd = chain_functions().forward
    xs, x = [], x0
    for a in _applied(z, uprev, M, P, ta, lag):
        x = rk4(lambda s, a=a: ca.vertcat(s[3:6], fwd(s[0:3], s[3:6], a + tint, pr)), x, h)
        xs.append(x)
    return xs


def predict_sensitivities(z, x0, uprev, tint, h, pr, M: int, P: int, ta, lag):
    """``[(x_j, ∂x_j/∂z)]`` for ``j = 1..P``: :func:`predict_expr`'s states with their
    exact derivatives (:func:`rk4_tangents`)."""
    X = ca.horzcat(x0, ca.SX(6, z.numel()))
    out = []
    for a in _applied(z, uprev, M, P, ta, lag):
        # ∂a/∂z is linear in z: identity blocks, (1 − β) with a lag
        X = rk4_tangents(X, a + tint, ca.jacobian(a, z), h, pr)
        out.append((X[:, 0], X[:, 1:]))
    return out


def rk4_tangents(X, tau, dtau, h, pr):
    """One :func:`rk4` step of the robot under the torque ``tau`` for ``X = [x | dx]``, a
    state and its tangents (6 × k) along the directions in which ``tau`` moves by
    ``dtau`` (3 × k): forward sensitivity through the RK4.  The state and its tangents
    travel as one matrix through the same :func:`rk4`, so the first column is computed by
    :func:`predict_expr`'s operations to the last bit, and the dynamics' derivative comes
    from :func:`exo.model.chain.forward_tangents` (for the NMPC's residual, 1.7× fewer
    operations than CasADi's forward mode through the whole prediction)."""

    def f(S):
        s, ds = S[:, 0], S[:, 1:]
        acc, dacc = forward_tangents(s[0:3], s[3:6], tau, pr, ds[0:3, :], ds[3:6, :], dtau)
        return ca.horzcat(ca.vertcat(s[3:6], acc), ca.vertcat(ds[3:6, :], dacc))

    return rk4(f, X, h)


def rk4(f, x, h):
    """One classical Runge–Kutta step of ``ẋ = f(x)`` (the prediction's and the
    observer's model: the same operations in the same order)."""
    k1 = f(x)
    k2 = f(x + h / 2 * k1)
    k3 = f(x + h / 2 * k2)
    k4 = f(x + h * k3)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def residual_expr(z, x0, uprev, tint, yd, h, pr, w, r2s, ta, lag, M: int, P: int):
    return _residual(predict_expr(z, x0, uprev, tint, h, pr, M, P, ta, lag), z, yd, w, r2s)


def _residual(xs, z, yd, w, r2s):
    return ca.vertcat(*[w * (yd - x) for x in xs], r2s * z)


def nmpc_syms(M: int):
    z = ca.SX.sym("z", 3 * M)
    x0, uprev, tint, yd = (ca.SX.sym(n, k) for n, k in
                           (("x0", 6), ("uprev", 3), ("tint", 3), ("yd", 6)))
    h, pr, w, r2s = ca.SX.sym("h"), ca.SX.sym("pr", 12), ca.SX.sym("w", 6), ca.SX.sym("r2s")
    ta, lag = ca.SX.sym("ta", 3), ca.SX.sym("lag", 6)
    return z, x0, uprev, tint, yd, h, pr, w, r2s, ta, lag


@cache
def build_nmpc_residual(P: int, M: int) -> ca.Function:
    """``nmpc_rj(z, x0, uprev, tint, yd, h, pr, w, r2s, ta, lag) -> (r, ∂r/∂z)`` (dense);
    ``ta``, ``lag``: the applied torque now and the torque lag's ``(e, β)``
    (:func:`predict_expr`; zeros: no lag).  ``r`` is :func:`residual_expr`'s to the last
    bit; ``∂r/∂z`` comes from :func:`predict_sensitivities`."""
    args = nmpc_syms(M)
    z, x0, uprev, tint, yd, h, pr, w, r2s, ta, lag = args
    pred = predict_sensitivities(z, x0, uprev, tint, h, pr, M, P, ta, lag)
    r = _residual([x for x, _ in pred], z, yd, w, r2s)
    J = ca.densify(ca.vertcat(*[-(ca.diag(w) @ dx) for _, dx in pred], r2s * ca.SX.eye(3 * M)))
    return ca.Function("nmpc_rj", list(args), ca.cse([r, J]),
                       ["z", "x0", "uprev", "tint", "yd", "h", "pr", "w", "r2s", "ta", "lag"],
                       ["r", "J"])


@cache
def build_nmpc_target() -> ca.Function:
    """``nmpc_target(x0, tint, tintd, c1, c2, lever) -> y_d`` (Eqs. 8–9)."""
    x0, tint, tintd = ca.SX.sym("x0", 6), ca.SX.sym("tint", 3), ca.SX.sym("tintd", 3)
    c1, c2, lever = ca.SX.sym("c1", 3), ca.SX.sym("c2", 3), ca.SX.sym("lever", 3)
    dF = (tint - tintd) / lever
    yd = ca.vertcat(x0[0:3] + c1 * dF, x0[3:6] + c2 * dF)
    return ca.Function("nmpc_target", [x0, tint, tintd, c1, c2, lever], [yd],
                       ["x0", "tint", "tintd", "c1", "c2", "lever"], ["yd"])


@cache
def build_nmpc_observer() -> ca.Function:
    """``nmpc_observer(xp, up, tp, dh, x, h, pr, gain, wout, jmask) -> (d_next, xpred, G)``:
    one update of the offset-free NMPC's input-disturbance estimate (Pannocchia & Rawlings
    2003): the robot model of the prediction (one RK4 step of ``h`` from the previous state
    ``xp`` under the previous ``T_R`` ``up``, ``T_int`` ``tp`` and the estimate ``dh``)
    predicts ``xpred``; the prediction error on the observed outputs (``wout``: 0/1 per
    state) moves ``dh`` by ``gain`` times its least-squares explanation through
    ``G = ∂xpred/∂d`` on the estimated joints (``jmask``: 0/1 per joint).  For a constant
    disturbance the linearised estimation error shrinks by ``1 − gain`` per step."""
    xp, x, wout = ca.SX.sym("xp", 6), ca.SX.sym("x", 6), ca.SX.sym("wout", 6)
    up, tp, dh, jmask = (ca.SX.sym(n, 3) for n in ("up", "tp", "dh", "jmask"))
    h, pr, gain = ca.SX.sym("h"), ca.SX.sym("pr", 12), ca.SX.sym("gain")
    X = rk4_tangents(ca.horzcat(xp, ca.SX(6, 3)), up + tp + dh, ca.SX.eye(3), h, pr)
    xpred, G = X[:, 0], X[:, 1:]  # G = ∂xpred/∂d
    Gs = ca.diag(wout) @ G @ ca.diag(jmask)  # the estimated joints' columns only
    A = Gs.T @ Gs + ca.diag(1 - jmask)  # block-diagonal: the fit on those joints exactly
    delta = ca.solve(A, Gs.T @ (wout * (x - xpred)))
    return ca.Function("nmpc_observer", [xp, up, tp, dh, x, h, pr, gain, wout, jmask],
                       ca.cse([dh + gain * delta, xpred, ca.densify(G)]),
                       ["xp", "up", "tp", "dh", "x", "h", "pr", "gain", "wout", "jmask"],
                       ["d_next", "xpred", "G"])
