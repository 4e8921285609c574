"""The chain's M, C, G against independent computations (SPEC §1–2)."""

import numpy as np
import pytest

from exo.model.chain import GRAVITY, Chain, chain_functions, slender_robot, winter_human

RNG = np.random.default_rng(7)


def _states(n=5):
    for _ in range(n):
        q = np.radians([90, 0, 0]) + RNG.uniform(-1.2, 1.2, 3)
        yield q, RNG.normal(0, 1.5, 3), RNG.normal(0, 3, 3)


def _lagrangian_numpy(params):
    """L(q, q̇) written independently of exo.model.chain: link COM velocities from the
    positions' analytic time derivatives, T = Σ ½ m v² + ½ I ω², V = Σ m g y."""
    m, L, Lc, I = (np.array(x) for x in (params.mass, params.length, params.com, params.inertia))

    def lag(q, qd):
        phi = np.cumsum(q)
        w = np.cumsum(qd)
        T = V = 0.0
        base = np.zeros(2)
        vbase = np.zeros(2)
        for i in range(3):
            e = np.array([np.cos(phi[i]), np.sin(phi[i])])
            de = np.array([-np.sin(phi[i]), np.cos(phi[i])]) * w[i]
            p = base + Lc[i] * e
            v = vbase + Lc[i] * de
            T += 0.5 * m[i] * v @ v + 0.5 * I[i] * w[i] ** 2
            V += m[i] * GRAVITY * p[1]
            base = base + L[i] * e
            vbase = vbase + L[i] * de
        return T - V

    return lag


@pytest.mark.parametrize("params", [winter_human(75, 1.75),
                                    slender_robot((2.5, 3.5, 5.0), (0.43, 0.43, 0.5), (0.5,) * 3)])
def test_euler_lagrange_by_finite_differences(params):
    """τ = d/dt ∂L/∂q̇ − ∂L/∂q evaluated by central differences of an independent L.
    Tolerance: second differences with step 1e-4 carry O(ε/δ²) ≈ 1e-8 rounding and
    O(δ²) ≈ 1e-8 truncation, on torques of order 1–100 N·m; 1e-5 N·m leaves margin."""
    chain, lag = Chain(params), _lagrangian_numpy(params)
    d = 1e-4
    for q, qd, qdd in _states():
        def dL_dqd(qq, vv):
            g = np.zeros(3)
            for i in range(3):
                e = np.eye(3)[i] * d
                g[i] = (lag(qq, vv + e) - lag(qq, vv - e)) / (2 * d)
            return g

        # d/dt ∂L/∂q̇ along (q + t q̇ + t²/2 q̈, q̇ + t q̈)
        ddt = (dL_dqd(q + d * qd + d * d / 2 * qdd, qd + d * qdd)
               - dL_dqd(q - d * qd + d * d / 2 * qdd, qd - d * qdd)) / (2 * d)
        dL_dq = np.array([(lag(q + np.eye(3)[i] * d, qd) - lag(q - np.eye(3)[i] * d, qd)) / (2 * d)
                          for i in range(3)])
        tau_fd = ddt - dL_dq
        tau = chain.M(q) @ qdd + chain.C(q, qd) @ qd + chain.G(q)
        np.testing.assert_allclose(tau, tau_fd, atol=1e-5, rtol=1e-6)


def test_mdot_minus_2c_is_skew_symmetric():
    """Christoffel-symbol C makes Ṁ − 2C skew (passivity).  Ṁ by central differences
    along q̇ with δ = 1e-6: error O(δ²) plus rounding 1e-10 relative, so 1e-7."""
    chain = Chain(winter_human(80, 1.9))
    for q, qd, _ in _states():
        d = 1e-6
        Md = (chain.M(q + d * qd) - chain.M(q - d * qd)) / (2 * d)
        S = Md - 2 * chain.C(q, qd)
        np.testing.assert_allclose(S + S.T, 0, atol=1e-7)


def test_forward_dynamics_inverts_the_equation_of_motion():
    """forward() is the closed form in absolute link angles (exo.model.chain.planar_terms) with
    Cramer's rule; it must equal M⁻¹(τ − C q̇ − G) with the Lagrangian's M, G and the
    Christoffel C to rounding (1e-9 on accelerations ~10²)."""
    chain = Chain(winter_human(60, 1.55))
    for q, qd, tau in _states():
        expect = np.linalg.solve(chain.M(q), tau * 20 - chain.C(q, qd) @ qd - chain.G(q))
        np.testing.assert_allclose(chain.forward(q, qd, tau * 20), expect, rtol=1e-9, atol=1e-9)


def test_gravity_matches_paper_eqs_4_to_6_term_by_term():
    p = winter_human(80, 1.9)
    m, L, Lc = p.mass, p.length, p.com
    g = GRAVITY
    for q, _, _ in _states():
        c1, c12, c123 = np.cos(q[0]), np.cos(q[0] + q[1]), np.cos(q.sum())
        G1 = (m[1] * g * Lc[1] * c12 + m[0] * g * Lc[0] * c1 + (m[1] + m[2]) * g * L[0] * c1
              + m[2] * g * Lc[2] * c123 + m[2] * g * L[1] * c12)
        G2 = m[1] * g * Lc[1] * c12 + m[2] * g * Lc[2] * c123 + m[2] * g * L[1] * c12
        G3 = m[2] * g * Lc[2] * c123
        np.testing.assert_allclose(Chain(p).G(q), [G1, G2, G3], rtol=1e-12, atol=1e-10)


def test_winter_values_at_75kg_175m():
    """SPEC §2's check values (given to 4 significant digits)."""
    p = winter_human(75, 1.75)
    np.testing.assert_allclose(p.mass, (6.975, 15.00, 50.85), rtol=1e-4)
    np.testing.assert_allclose(p.length, (0.4305, 0.4288, 0.5040), atol=5e-5)
    np.testing.assert_allclose(p.com[0] / p.length[0], 0.567)


def test_unforced_undamped_chain_conserves_energy():
    """RK4 at 1e-4 s over 1 s of free swinging: the method's error is O(h⁴) ~ 1e-8 of the
    energy scale (~100 J), so a drift above 1e-6 relative means wrong C or G."""
    chain = Chain(winter_human(75, 1.75))
    q, qd = np.radians([100.0, 20.0, -30.0]), np.array([0.5, -1.0, 1.0])
    E0 = chain.energy(q, qd)
    h = 1e-4

    def f(x):
        return np.concatenate([x[3:], chain.forward(x[:3], x[3:], np.zeros(3))])

    x = np.concatenate([q, qd])
    for _ in range(10000):
        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert abs(chain.energy(x[:3], x[3:]) - E0) < 1e-6 * abs(E0) + 1e-6
    assert np.linalg.norm(x[3:]) > 0.5  # it really moved


def test_standing_has_zero_gravity_torque_and_deep_squat_sign():
    """Upright every gravity torque is zero (SPEC §1).  At a deep squat, the desired
    interaction torque −G_e cancels the human's static torque T_H = G_h + T_int exactly
    when robot and human angles agree, and at least halves it (never doubles it) at the
    loaded knee and hip with a 3° misalignment of every robot joint (the ankle's torque
    is near zero with the COM over the foot, so a ratio there says nothing)."""
    chain = Chain(winter_human(75, 1.75))
    np.testing.assert_allclose(chain.G(np.radians([90, 0, 0])), 0, atol=1e-10)
    q = np.radians([62.0, 110.0, -126.0])
    G_h = chain.G(q)
    np.testing.assert_allclose(G_h + (-chain.G(q)), 0, atol=1e-12)
    T_H = G_h - chain.G(q + np.radians(3.0))
    assert np.all(np.abs(T_H[1:]) < 0.5 * np.abs(G_h[1:]))


def test_inverse_dynamics_is_the_lagrangians():
    """``inverse`` (the closed form the human's brain uses) is M q̈ + C q̇ + G with the
    Lagrangian's Christoffel C, to rounding (1e-9 N·m on torques up to ~10³)."""
    p = winter_human(95, 1.95)
    chain, inv = Chain(p), chain_functions().inverse
    for q, qd, qdd in _states():
        expect = chain.M(q) @ qdd + chain.C(q, qd) @ qd + chain.G(q)
        got = np.array(inv(q, qd, qdd, p.vector())).ravel()
        np.testing.assert_allclose(got, expect, rtol=1e-10, atol=1e-9)
