"""An LQR baseline: the interaction torque's error regulated by a linear-quadratic regulator
of the robot and its straps linearised at standing, the person held still.

The robot (SPEC §3, Eq. 1) is ``M_R(θ) θ̈ + C_R θ̇ + G_R(θ) + d = T_R + T_int`` and the straps
(SPEC §4) give ``T_int = K_s (θ_h − θ_R) + B_s (θ̇_h − θ̇_R)``.  The law

    T_R = G_R(θ_R) − T_intd + τ,   τ = −K s,   s = (∫ε dt, ε, θ̇_R),   ε = T_int − T_intd

feeds the robot's gravity and the desired interaction torque forward, which leaves
``M_R θ̈_R = τ + ε − d − C_R θ̇_R``.  Linearised at standing (θ = (90°, 0°, 0°), θ̇ = 0,
``M₀ = M_R(standing)``) with the person and T_intd held still over a step, ``ε̇ = −K_s θ̇_R −
B_s θ̈_R``: the model

    d/dt (∫ε, ε, θ̇_R) = [[0, I, 0], [0, −B_s M₀⁻¹, −K_s], [0, M₀⁻¹, 0]] s + [0; −B_s M₀⁻¹; M₀⁻¹] τ

held over a control step h (zero-order hold, exact by the matrix exponential).  K is its
infinite-horizon discrete LQR gain for the stage cost ``sᵀ Q s + r τᵀ τ`` (``Q`` from
``lqr.q_integral``, ``q_error``, ``q_velocity``), from the discrete algebraic Riccati
equation.  T_R moves at most ``nmpc.du_max`` per step, as the expert's does.  Everything K
uses is measured (the cuff torque, the encoders' velocity); the integral runs over control
steps.  Unlike the NMPC it has no horizon, no solver and no model of the person's motion:
the straps' damping is in its model, which is what keeps a force loop through them from
ringing at the Nyquist frequency (a law without it, on the admittance target of Eqs. 8–9,
reverses 60–99 % of its moves; docs/controllers.md).
"""

from __future__ import annotations

import numpy as np

from exo.config.registry import BuildInputs, ControllerSpec, register
from exo.config.section import NonNegFloat, PosFloat, Strict

STANDING = np.array([np.pi / 2, 0.0, 0.0])
"""Where the robot is linearised: upright, every gravity torque zero (SPEC §1)."""


class LqrSection(Strict):
    """The LQR baseline (``lqr``): its stage cost per joint (the move bound is the
    expert's ``nmpc.du_max``)."""

    q_integral: tuple[NonNegFloat, NonNegFloat, NonNegFloat] = (100.0, 100.0, 100.0)
    """Weight on ∫ε dt, 1/(N·m·s)² (integral action: a slow disturbance leaves no offset)."""
    q_error: tuple[NonNegFloat, NonNegFloat, NonNegFloat] = (1.0, 1.0, 1.0)
    """Weight on ε = T_int − T_intd, 1/(N·m)²."""
    q_velocity: tuple[NonNegFloat, NonNegFloat, NonNegFloat] = (0.0, 0.0, 0.0)
    """Weight on θ̇_R, s²/rad²."""
    r: PosFloat = 0.01
    """Weight on the feedback torque τ, 1/(N·m)²."""


def continuous_model(M0: np.ndarray, Ks: np.ndarray, Bs: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of ``ṡ = A s + B τ``, ``s = (∫ε, ε, θ̇_R)`` (module doc)."""
    n = len(M0)
    Minv = np.linalg.inv(M0)
    Z, I = np.zeros((n, n)), np.eye(n)
    Ks, Bs = np.diag(Ks), np.diag(Bs)
    A = np.block([[Z, I, Z], [Z, -Bs @ Minv, -Ks], [Z, Minv, Z]])
    B = np.vstack([Z, -Bs @ Minv, Minv])
    return A, B


def hold(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The zero-order-hold discretisation ``(e^{Ah}, ∫₀ʰ e^{As} ds B)`` (one matrix
    exponential of the augmented system)."""
    from scipy.linalg import expm  # here, not at the top: the schema imports this module

    n, m = B.shape
    E = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * h)
    return E[:n, :n], E[:n, n:]


def lqr_gain(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    """``(K, P)``: the discrete LQR gain ``K = (R + BᵀPB)⁻¹ BᵀPA`` and the Riccati solution
    ``P`` (SciPy's ``solve_discrete_are``)."""
    from scipy.linalg import solve_discrete_are

    P = solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, P


class LqrController:
    """The LQR baseline behind the controller interface (module doc)."""

    name = "lqr"
    kernels = None  # no NMPC: the loop uses its own compiled functions
    last_solve = None
    last_parts = None

    def __init__(self, section: LqrSection, du_max: float):
        self.section = section
        self.du_max = du_max
        self.K: np.ndarray | None = None
        self.h = float("nan")
        self.integral = np.zeros(3)
        self._robot = None

    def reset(self, case) -> None:
        """Linearise the case's robot and straps at standing and solve the Riccati equation
        at its control step."""
        from exo.model.chain import Chain  # CasADi's: only when a run starts

        self._robot = Chain(case.robot)
        self.h = case.control_step
        A, B = continuous_model(self._robot.M(STANDING), case.strap[0:3], case.strap[3:6])
        Ad, Bd = hold(A, B, self.h)
        c = self.section
        Q = np.diag(np.concatenate([c.q_integral, c.q_error, c.q_velocity]).astype(float))
        self.K, _ = lqr_gain(Ad, Bd, Q, c.r * np.eye(3))
        self.integral[:] = 0.0

    def step(self, obs) -> np.ndarray:
        err = obs.tint - obs.tintd
        self.integral += self.h * err
        tau = -self.K @ np.concatenate([self.integral, err, obs.dtheta])
        u = self._robot.G(obs.theta) - obs.tintd + tau
        prev = obs.tr_prev
        return prev + np.clip(u - prev, -self.du_max, self.du_max)

    def set_applied(self, u: np.ndarray) -> None:
        """Nothing to do: the move bound starts from the observation's applied torque."""

    def run_meta(self) -> dict:
        return {}


def build(inp: BuildInputs) -> LqrController:
    return LqrController(inp.section("lqr"), inp.section("nmpc").du_max)


register(ControllerSpec(
    "lqr", "LQR", build, section="lqr", section_model=LqrSection, order=60,
    summary="an LQR of the robot and straps linearised at standing"))
