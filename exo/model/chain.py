"""Planar three-link chain (shank, thigh, upper body) for the human and the robot.

Conventions (SPEC §1): sagittal plane, x forward, y up, the ankle at the origin.
``θ1`` is the shank angle from the horizontal, ``θ2`` the knee angle relative to the
shank and ``θ3`` the hip angle relative to the thigh, so the absolute link angles are

.. math:: φ_1 = θ_1,\\quad φ_2 = θ_1 + θ_2,\\quad φ_3 = θ_1 + θ_2 + θ_3 .

Link ``i`` has mass ``m_i``, length ``L_i``, centre of mass ``Lc_i`` from its lower joint
and moment of inertia ``I_i`` about its centre of mass.  The equations of motion

.. math:: M(θ)\\ddot θ + C(θ, \\dot θ)\\dot θ + G(θ) = τ

follow from the Lagrangian: ``M = Σ m_i J_viᵀ J_vi + I_i J_ωiᵀ J_ωi``, ``C`` from the
Christoffel symbols of ``M`` (so ``Ṁ − 2C`` is skew-symmetric) and ``G = ∂V/∂θ`` with
``V = Σ m_i g y_ci``.

A chain's parameters travel as one vector ``p = (m, L, Lc, I)`` of 12 numbers, so one set
of CasADi functions serves the human and the robot alike (and compiled code does not
depend on a body).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

JOINTS = ("ankle", "knee", "hip")
"""Joint names, in the order of every per-joint array."""
N_PARAMS = 12
GRAVITY = 9.81

# Winter (2009), Table 4.1: segment mass / total mass, length / height, COM from the
# lower (proximal-in-our-chain) joint / length, radius of gyration about the COM / length.
# Shank and thigh masses are doubled: both legs are lumped into one sagittal chain.
WINTER_MASS = (2 * 0.0465, 2 * 0.100, 0.678)
WINTER_LENGTH = (0.246, 0.245, 0.288)
WINTER_COM = (1 - 0.433, 1 - 0.433, 0.626)
WINTER_GYRATION = (0.302, 0.323, 0.496)


@dataclass(frozen=True)
class ChainParams:
    """Inertial parameters of a three-link chain (SI units)."""

    mass: tuple[float, float, float]
    length: tuple[float, float, float]
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]

    def vector(self) -> np.ndarray:
        """The 12-vector ``(m, L, Lc, I)`` the CasADi functions take."""
        return np.array([*self.mass, *self.length, *self.com, *self.inertia], dtype=float)


def winter_human(mass: float, height: float) -> ChainParams:
    """Human segment parameters from total mass (kg) and height (m), Winter Table 4.1."""
    m = tuple(f * mass for f in WINTER_MASS)
    L = tuple(f * height for f in WINTER_LENGTH)
    Lc = tuple(f * li for f, li in zip(WINTER_COM, L, strict=True))
    Icom = tuple(mi * (k * li) ** 2 for mi, k, li in zip(m, WINTER_GYRATION, L, strict=True))
    return ChainParams(m, L, Lc, Icom)  # type: ignore[arg-type]


def slender_robot(
    masses: tuple[float, float, float],
    lengths: tuple[float, float, float],
    com_fraction: tuple[float, float, float],
) -> ChainParams:
    """Robot links as slender rods: inertia ``m L² / 12`` about the COM."""
    Lc = tuple(f * li for f, li in zip(com_fraction, lengths, strict=True))
    Icom = tuple(mi * li**2 / 12.0 for mi, li in zip(masses, lengths, strict=True))
    return ChainParams(tuple(masses), tuple(lengths), Lc, Icom)  # type: ignore[arg-type]


def _split(p):
    return p[0:3], p[3:6], p[6:9], p[9:12]


def com_positions(q, p):
    """COM positions ``(x_i, y_i)`` of the three links, SX or numpy."""
    lib = ca if isinstance(q, (ca.SX, ca.MX)) else np
    _m, L, Lc, _ = _split(p)
    phi = [q[0], q[0] + q[1], q[0] + q[1] + q[2]]
    xs, ys = [], []
    bx, by = 0, 0
    for i in range(3):
        xs.append(bx + Lc[i] * lib.cos(phi[i]))
        ys.append(by + Lc[i] * lib.sin(phi[i]))
        bx = bx + L[i] * lib.cos(phi[i])
        by = by + L[i] * lib.sin(phi[i])
    return xs, ys


def potential_energy(q, p):
    """``V = Σ m_i g y_ci`` (SPEC §1)."""
    m = p[0:3]
    _, ys = com_positions(q, p)
    return sum(m[i] * GRAVITY * ys[i] for i in range(3))


@dataclass(frozen=True)
class ChainFunctions:
    """CasADi functions of one chain, all taking the parameter vector ``p`` last.

    ``M(q, p)``, ``C(q, qd, p)``, ``G(q, p)`` (the Lagrangian's, :func:`chain_expressions`),
    ``energy(q, qd, p) -> (T, V)``; and in the closed form of :func:`planar_terms`, which
    every loop uses: ``forward(q, qd, tau, p) -> qdd``, ``inverse(q, qd, qdd, p) -> tau``
    and ``forward_derivative(q, qd, a, p) -> (M_φ, K_q, K_qd)``, the pieces of the forward
    dynamics' derivative (:func:`forward_tangents`).
    """

    M: ca.Function
    C: ca.Function
    G: ca.Function
    forward: ca.Function
    inverse: ca.Function
    energy: ca.Function
    forward_derivative: ca.Function


def chain_expressions(q: ca.SX, qd: ca.SX, p: ca.SX):
    """Symbolic ``M, C, G`` of the chain (see the module docstring)."""
    m, _, _, Icom = _split(p)
    xs, ys = com_positions(q, p)
    M = ca.SX.zeros(3, 3)
    for i in range(3):
        pos = ca.vertcat(xs[i], ys[i])
        Jv = ca.jacobian(pos, q)
        Jw = ca.DM([[1 if j <= i else 0 for j in range(3)]])
        M += m[i] * (Jv.T @ Jv) + Icom[i] * (Jw.T @ Jw)
    M = ca.simplify(M)
    # Christoffel symbols of the first kind: C_kj = Σ_i ½ (∂M_kj/∂q_i + ∂M_ki/∂q_j − ∂M_ij/∂q_k) q̇_i
    dM = [ca.jacobian(M[:, j], q) for j in range(3)]  # dM[j][k, i] = ∂M_kj/∂q_i
    C = ca.SX.zeros(3, 3)
    for k in range(3):
        for j in range(3):
            C[k, j] = sum(
                0.5 * (dM[j][k, i] + dM[i][k, j] - dM[j][i, k]) * qd[i] for i in range(3)
            )
    G = ca.gradient(potential_energy(q, p), q)
    return M, C, G


def solve3(A, b):
    """``A⁻¹ b`` for a symbolic 3×3 ``A`` by Cramer's rule (far fewer operations than a
    generic symbolic factorisation; ``A = M`` is symmetric positive definite here)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    c10 = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c11 = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c12 = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    c20 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c21 = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c22 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    return ca.vertcat(c00 * b[0] + c10 * b[1] + c20 * b[2],
                      c01 * b[0] + c11 * b[1] + c21 * b[2],
                      c02 * b[0] + c12 * b[1] + c22 * b[2]) / det


def planar_terms(q, qd, p):
    """The equations of motion in the absolute link angles ``φ = S q`` (``S`` lower
    triangular ones: ``φ_a = θ_1 + … + θ_a``), the closed form of a planar chain:

    .. math:: Σ_b D_{ab} \\cos(φ_a − φ_b)\\,\\ddot φ_b + Σ_b D_{ab} \\sin(φ_a − φ_b)\\,\\dot φ_b^2
              + g E_a \\cos φ_a = Q_a,

    with ``E_a = m_a Lc_a + L_a Σ_{i>a} m_i``, ``D_aa = I_a + m_a Lc_a² + L_a² Σ_{i>a} m_i``,
    ``D_ab = L_a E_b`` for ``a < b`` (symmetric) and the joint torques entering as
    ``Q = S⁻ᵀ τ`` (``Q_a = τ_a − τ_{a+1}``).  Returns ``(M_φ, c_φ, g_φ)``; the joint-space
    terms are ``M = Sᵀ M_φ S``, ``C q̇ = Sᵀ c_φ``, ``G = Sᵀ g_φ`` (the tests hold them to the
    Lagrangian's).  The angle differences are the joint angles themselves (``φ_2 − φ_1 =
    θ_2``, …), so a forward evaluation costs about a quarter of the operations of the
    Lagrangian's symbolic form, and three sines and cosines."""
    m, L, Lc, inertia = _split(p)
    above = (m[1] + m[2], m[2], 0)  # mass beyond each link's far joint
    E = [m[a] * Lc[a] + L[a] * above[a] for a in range(3)]
    D = [[None] * 3 for _ in range(3)]
    for a in range(3):
        D[a][a] = inertia[a] + m[a] * Lc[a] ** 2 + L[a] ** 2 * above[a]
        for b in range(a + 1, 3):
            D[a][b] = D[b][a] = L[a] * E[b]
    # three sines and cosines of the joint angles, the rest by the angle-sum identities
    # (the trigonometric calls were most of an evaluation's time)
    sj = [ca.sin(q[i]) for i in range(3)]
    cj = [ca.cos(q[i]) for i in range(3)]
    s23, c23 = sj[1] * cj[2] + cj[1] * sj[2], cj[1] * cj[2] - sj[1] * sj[2]
    cos = {(0, 1): cj[1], (1, 2): cj[2], (0, 2): c23}  # cos(φ_a − φ_b), a < b
    sin = {(0, 1): -sj[1], (1, 2): -sj[2], (0, 2): -s23}  # sin(φ_a − φ_b) = −sin(θ…)
    s12, c12 = sj[0] * cj[1] + cj[0] * sj[1], cj[0] * cj[1] - sj[0] * sj[1]
    cos_phi = (cj[0], c12, c12 * cj[2] - s12 * sj[2])
    dphi = (qd[0], qd[0] + qd[1], qd[0] + qd[1] + qd[2])
    sq = [v * v for v in dphi]
    Mphi = ca.SX(3, 3)
    c = []
    for a in range(3):
        Mphi[a, a] = D[a][a]
        terms = []
        for b in range(3):
            if b == a:
                continue
            k, sign = ((a, b), 1) if a < b else ((b, a), -1)  # sin is odd, cos even
            Mphi[a, b] = D[a][b] * cos[k]
            terms.append(sign * D[a][b] * sin[k] * sq[b])
        c.append(terms[0] + terms[1])
    g = ca.vertcat(*[GRAVITY * E[a] * cos_phi[a] for a in range(3)])
    return Mphi, ca.vertcat(*c), g


def _joint_to_link(v):
    """``S v``: relative joint rates to absolute link rates (cumulative sums; rows of a
    3 × k ``v``)."""
    return ca.vertcat(v[0, :], v[0, :] + v[1, :], v[0, :] + v[1, :] + v[2, :])


def _link_to_joint_torque(Q):
    """``Sᵀ Q``: link-space generalised forces to joint torques (rows of a 3 × k ``Q``)."""
    return ca.vertcat(Q[0, :] + Q[1, :] + Q[2, :], Q[1, :] + Q[2, :], Q[2, :])


def _link_to_joint(v):
    """``S⁻¹ v``: absolute link accelerations to relative joint ones (differences)."""
    return ca.vertcat(v[0, :], v[1, :] - v[0, :], v[2, :] - v[1, :])


def _joint_torque_to_link(tau):
    """``S⁻ᵀ τ``: joint torques as link-space generalised forces (rows of a 3 × k
    ``tau``)."""
    return ca.vertcat(tau[0, :] - tau[1, :], tau[1, :] - tau[2, :], tau[2, :])


@cache
def chain_functions() -> ChainFunctions:
    """Build (once per process) the chain's CasADi functions."""
    q, qd, tau = ca.SX.sym("q", 3), ca.SX.sym("qd", 3), ca.SX.sym("tau", 3)
    a = ca.SX.sym("a", 3)
    p = ca.SX.sym("p", N_PARAMS)
    M, C, G = chain_expressions(q, qd, p)
    Mphi, c, g = planar_terms(q, qd, p)
    phidd = solve3(Mphi, _joint_torque_to_link(tau) - c - g)
    qdd = ca.cse(_link_to_joint(phidd))
    kinetic = 0.5 * qd.T @ M @ qd
    # φ̈ solves M_φ(q) φ̈ + c_φ(q, q̇) + g_φ(q) = S⁻ᵀ τ, so (implicit function theorem)
    # dφ̈ = M_φ⁻¹ (S⁻ᵀ dτ − K_q dq − K_qd dq̇), K_q = ∂(M_φ S a + c_φ + g_φ)/∂q and
    # K_qd = ∂c_φ/∂q̇ at a = q̈, and dq̈ = S⁻¹ dφ̈
    resid = Mphi @ _joint_to_link(a) + c + g
    derivative = ca.cse([Mphi, ca.jacobian(resid, q), ca.jacobian(c, qd)])
    return ChainFunctions(
        M=ca.Function("M", [q, p], [M]),
        C=ca.Function("C", [q, qd, p], [C]),
        G=ca.Function("G", [q, p], [G]),
        forward=ca.Function("forward", [q, qd, tau, p], [qdd]),
        inverse=ca.Function("inverse", [q, qd, a, p], [ca.cse(_link_to_joint_torque(resid))]),
        energy=ca.Function("energy", [q, qd, p], [kinetic, potential_energy(q, p)]),
        forward_derivative=ca.Function("forward_derivative", [q, qd, a, p], derivative),
    )


def forward_tangents(q, qd, tau, p, dq, dqd, dtau):
    """``(q̈, dq̈)``: the forward dynamics (the same operations as
    ``chain_functions().forward``) and its derivative along the columns of ``(dq, dq̇, dτ)``
    (each 3 × k, SX), from :attr:`ChainFunctions.forward_derivative`: one small Jacobian
    of the closed form per evaluation and a 3 × 3 solve per direction, where CasADi's
    forward mode through the solve costs several times as many operations per direction."""
    cf = chain_functions()
    qdd = cf.forward(q, qd, tau, p)
    Mphi, K_q, K_qd = cf.forward_derivative(q, qd, qdd, p)
    rhs = _joint_torque_to_link(dtau) - K_q @ dq - K_qd @ dqd
    return qdd, ca.horzcat(*[_link_to_joint(solve3(Mphi, rhs[:, k])) for k in range(rhs.shape[1])])


class Chain:
    """A chain bound to numeric parameters, for numeric evaluation (tests, plots).

    Parameters
    ----------
    params
        The chain's inertial parameters.
    """

    def __init__(self, params: ChainParams):
        self.params = params
        self.p = params.vector()
        self._f = chain_functions()

    def M(self, q) -> np.ndarray:
        return np.array(self._f.M(q, self.p))

    def C(self, q, qd) -> np.ndarray:
        return np.array(self._f.C(q, qd, self.p))

    def G(self, q) -> np.ndarray:
        return np.array(self._f.G(q, self.p)).ravel()

    def forward(self, q, qd, tau) -> np.ndarray:
        return np.array(self._f.forward(q, qd, tau, self.p)).ravel()

    def energy(self, q, qd) -> float:
        T, V = self._f.energy(q, qd, self.p)
        return float(T) + float(V)

    def com_x(self, q) -> float:
        """Whole-body COM's horizontal position over the ankle (m)."""
        xs, _ = com_positions(np.asarray(q, float), self.p)
        return float(np.dot(self.p[0:3], xs) / self.p[0:3].sum())
