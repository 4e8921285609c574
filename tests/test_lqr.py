"""The LQR baseline (exo/control/lqr.py): its model, its gain and its closed loop, each
against something independent of the code that computes it."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from exo.control.lqr import STANDING, LqrController, LqrSection, continuous_model, hold, lqr_gain
from exo.model.chain import Chain


@pytest.fixture(scope="module")
def robot(smoke_cfg):
    from exo.sim.case import make_case

    case = make_case(smoke_cfg, mass=80.0, height=1.9, cycle_time=1.75, trajectory=0,
                     control_step=0.002)
    return case


def test_the_model_is_the_robot_and_straps_at_standing(robot):
    """B's velocity rows are the robot's forward dynamics at standing (no gravity torque
    there, no velocity: θ̈ = M₀⁻¹ τ, from exo's chain, not from the module's inverse);
    ε's rows are −B_s of that plus −K_s θ̇ (T_int's derivative with the person still)."""
    chain = Chain(robot.robot)
    A, B = continuous_model(chain.M(STANDING), robot.strap[0:3], robot.strap[3:6])
    tau = np.array([3.0, -2.0, 1.5])
    acc = chain.forward(STANDING, np.zeros(3), tau)
    np.testing.assert_allclose(B[6:9] @ tau, acc, rtol=1e-12)
    v = np.array([0.3, -0.1, 0.2])
    s = np.concatenate([np.zeros(3), np.zeros(3), v])
    eps_dot = A[3:6] @ s + B[3:6] @ tau
    np.testing.assert_allclose(eps_dot, -robot.strap[0:3] * v - robot.strap[3:6] * acc,
                               rtol=1e-12)


def test_the_hold_is_exact_against_an_ode_solver(robot):
    """Zero-order hold by the matrix exponential against RK45 over one step at a relative
    tolerance of 1e-12 (the solver's own error at that setting, well under the 1e-8
    asserted; the model is linear, so nothing else differs)."""
    chain = Chain(robot.robot)
    A, B = continuous_model(chain.M(STANDING), robot.strap[0:3], robot.strap[3:6])
    h = 0.002
    Ad, Bd = hold(A, B, h)
    rng = np.random.default_rng(0)
    s0, tau = rng.normal(size=9), rng.normal(size=3)
    sol = solve_ivp(lambda t, s: A @ s + B @ tau, (0, h), s0, method="RK45", rtol=1e-12,
                    atol=1e-14)
    np.testing.assert_allclose(Ad @ s0 + Bd @ tau, sol.y[:, -1], rtol=1e-8, atol=1e-10)


def test_the_gain_is_the_riccati_recursions_fixed_point(robot):
    """SciPy's DARE against the Riccati recursion iterated from P = Q to convergence (a
    second, naive solver); the closed loop's spectral radius below one."""
    chain = Chain(robot.robot)
    Ad, Bd = hold(*continuous_model(chain.M(STANDING), robot.strap[0:3], robot.strap[3:6]), 0.002)
    c = LqrSection()
    Q = np.diag(np.concatenate([c.q_integral, c.q_error, c.q_velocity]))
    R = c.r * np.eye(3)
    K, P = lqr_gain(Ad, Bd, Q, R)
    Pi = Q.copy()
    for _ in range(200_000):
        Ki = np.linalg.solve(R + Bd.T @ Pi @ Bd, Bd.T @ Pi @ Ad)
        Pn = Q + Ad.T @ Pi @ (Ad - Bd @ Ki)
        if np.max(np.abs(Pn - Pi)) <= 1e-10 * np.max(np.abs(Pn)):
            Pi = Pn
            break
        Pi = Pn
    else:
        pytest.fail("the Riccati recursion did not converge")
    Ki = np.linalg.solve(R + Bd.T @ Pi @ Bd, Bd.T @ Pi @ Ad)
    # the recursion stops at a relative step of 1e-10; its distance to the fixed point is
    # that over (1 − the contraction), under 1e-6 of K here
    np.testing.assert_allclose(K, Ki, rtol=1e-6, atol=1e-6 * np.max(np.abs(K)))
    np.testing.assert_allclose(P, Pi, rtol=1e-6, atol=1e-6 * np.max(np.abs(P)))
    assert np.max(np.abs(np.linalg.eigvals(Ad - Bd @ K))) < 1.0


def test_standing_still_it_holds_gravity_and_the_desired_torque(robot):
    """With no error and no motion the law is its feedforward: T_R = G_R(θ) − T_intd."""
    from exo.sim.protocol import Observation

    ctl = LqrController(LqrSection(), du_max=1e9)
    ctl.reset(robot)
    theta = np.radians([80.0, 20.0, -15.0])
    tintd = np.array([10.0, -20.0, 5.0])
    obs = Observation.make(0.0, theta, np.zeros(3), tintd, tintd, np.zeros(3), robot.lever_arm)
    np.testing.assert_allclose(ctl.step(obs), Chain(robot.robot).G(theta) - tintd, rtol=1e-12)


def test_lqr_tracks_the_unseen_case_smoothly(smoke_cfg):
    """The closed loop on the unseen body (80 kg / 1.90 m, 1.75 s, the disturbance):
    stable, within the population bounds at every joint, no ringing (no moves reversing,
    as the expert's; measured 0.14 / 0.04 / 0.05 of RMS T_intd)."""
    from exo.config.registry import make_controller
    from exo.sim.case import make_case
    from exo.sim.metrics import run_metrics
    from exo.sim.simulator import simulate

    case = make_case(smoke_cfg, mass=80.0, height=1.9, cycle_time=1.75, trajectory=0,
                     control_step=0.002, disturbance=True)
    run = simulate(case, make_controller("lqr", smoke_cfg, None))
    m = run_metrics(run, simulate(case, None))
    assert run.outcome == "ok"
    bounds = np.asarray(smoke_cfg.evaluation.population.error_bounds)
    assert np.all(np.asarray(m["relative_tracking_error"]) <= bounds), m["relative_tracking_error"]
    assert max(m["reversing_moves_pct"]) < 1.0, m["reversing_moves_pct"]


def test_lqr_is_registered_with_its_section_in_the_keys(paper_cfg):
    """The registry gives the name, the label and the section; the section enters a
    closed-loop stage's key when the stage runs the controller."""
    from exo.config import registry
    from exo.config.names import CONTROLLER_LABELS, CONTROLLERS, EVALUATED
    from exo.pipeline.keys import data_key
    from exo.pipeline.load import apply_overrides, resolved_dict, validate
    from exo.pipeline.stage_graph import SIMULATE

    assert "lqr" in CONTROLLERS and "lqr" not in EVALUATED and CONTROLLER_LABELS["lqr"] == "LQR"
    assert registry.sections()["lqr"] is LqrSection and paper_cfg.lqr == LqrSection()
    assert "lqr" not in SIMULATE.config(paper_cfg)
    cfg = validate(apply_overrides(resolved_dict(paper_cfg), ["lqr.r=0.02"]))
    assert SIMULATE.key(cfg) == SIMULATE.key(paper_cfg)  # the simulated NMPC reads no lqr
    run = validate(apply_overrides(resolved_dict(cfg), ["simulate.controller=lqr"]))
    assert SIMULATE.config(run)["lqr"]["r"] == 0.02
    assert SIMULATE.key(run) != SIMULATE.key(cfg)
    assert data_key(run) == data_key(paper_cfg)  # gen-data runs the expert alone


def test_a_controllers_section_is_in_the_key_of_every_stage_that_runs_it(paper_cfg, monkeypatch):
    """Whole, defaults included, where the stage may run the controller (so a new default
    of the section moves the key); absent where it cannot.  The unseen case's controllers
    enter evaluate's key as the list that runs: a registry whose default list differs from
    the paper's five gives another key."""
    from exo.config import registry
    from exo.pipeline.load import apply_overrides, resolved_dict, validate
    from exo.pipeline.stage_graph import CERTIFY, EVALUATE, SIMULATE

    def with_(*sets):
        return validate(apply_overrides(resolved_dict(paper_cfg), list(sets)))

    sim = with_("simulate.controller=lqr")
    assert SIMULATE.config(sim)["lqr"] == LqrSection().model_dump(mode="json")
    pop = with_("evaluation.population.controllers=[nmpc, lqr]")
    assert "lqr" in EVALUATE.config(pop) and "lqr" not in SIMULATE.config(pop)
    assert "lqr" in CERTIFY.config(with_("certify.controllers=[lqr]"))
    base = EVALUATE.key(paper_cfg)
    real = registry.names
    monkeypatch.setattr(registry, "names", lambda **kw: (*real(**kw), "lqr")
                        if kw.get("evaluated") else real(**kw))
    assert EVALUATE.config(paper_cfg)["evaluation"]["controllers"][-1] == "lqr"
    assert EVALUATE.key(paper_cfg) != base
