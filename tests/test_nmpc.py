"""The NMPC expert against an independent solver (IPOPT) and its own constraints."""

from pathlib import Path

import numpy as np
import pytest

import exo.native.cbuild as cbuild
import exo.nmpc.kernels as kernels_mod
from exo.hybrid.expert import NmpcController
from exo.model.chain import slender_robot, winter_human
from exo.native.layout import NMPC_STEP
from exo.nmpc.kernels import load_kernels
from exo.nmpc.problem import NmpcProblem
from exo.nmpc.solver import GaussNewtonSolver, IpoptSolver
from exo.pipeline.load import load_config
from exo.sim.case import make_case
from exo.sim.simulator import simulate


@pytest.fixture(scope="module")
def problem(paper_cfg):
    human = winter_human(75, 1.70)
    robot = slender_robot(paper_cfg.robot.masses, human.length, paper_cfg.robot.com_fraction)
    return NmpcProblem.from_config(paper_cfg, robot, 0.002)


def _sample_states(n, seed=3):
    rng = np.random.default_rng(seed)
    for i in range(n):
        x0 = np.concatenate([np.radians([75, 70, -90]) + rng.normal(0, 0.2, 3),
                             rng.normal(0, 1.0, 3)])
        uprev = rng.normal(0, 40, 3)
        tint = rng.normal(0, 30, 3)
        # small force errors give interior optima, large ones saturate |Δu| ≤ du_max
        tintd = tint + rng.normal(0, 0.3 if i % 2 else 20, 3)
        yield x0, uprev, tint, tintd


def test_first_move_matches_tight_ipopt(problem, kernels):
    """First move T_R(k) agrees with IPOPT (tol 1e-12 on the 1e5-scaled cost) within
    1e-6 N·m, the issue's bound; at active bounds IPOPT stays ~5e-8 inside them, so this
    is the interior-point method's own offset, not Gauss–Newton's error."""
    gn, ip = GaussNewtonSolver(problem, kernels), IpoptSolver(problem)
    active = 0
    for x0, uprev, tint, tintd in _sample_states(16):
        gn.reset()
        a, b = gn.solve(x0, uprev, tint, tintd), ip.solve(x0, uprev, tint, tintd)
        assert a.success, a.status_name
        np.testing.assert_allclose(a.u, b.u, atol=1e-6)
        active += np.any(np.isclose(np.abs(a.z), problem.du_max))
    assert 0 < active < 16  # both interior and bound-active optima were exercised


def test_compiled_and_interpreted_agree(problem, kernels):
    """Same algorithm, two implementations (C active set vs SciPy BVLS): 1e-8 N·m."""
    interp = load_kernels(kernels.substeps, 3, 3, "interpreted")
    a_s, b_s = GaussNewtonSolver(problem, kernels), GaussNewtonSolver(problem, interp)
    assert not b_s.compiled
    for x0, uprev, tint, tintd in _sample_states(6, seed=11):
        a_s.reset()
        b_s.reset()
        a, b = a_s.solve(x0, uprev, tint, tintd), b_s.solve(x0, uprev, tint, tintd)
        np.testing.assert_allclose(a.u, b.u, atol=1e-8)
        assert a.status == b.status


def test_rate_bound_holds_in_closed_loop_including_active_steps(paper_cfg, kernels):
    """|T_R(k) − T_R(k−1)| ≤ du_max on every step (the solver clips iterates to the box,
    so only rounding, 1e-9 N·m, is allowed), in a fast squat where the bound is active: the
    paper's gains read per step, whose 2 ms loop rings on this light body (the project's
    expert never reaches the bound here)."""
    literal = load_config("configs/paper.yaml", [
        "nmpc.reference_step=null", "nmpc.c1=[0.05, 0.05, 0.1]", "nmpc.c2=[0.01, 0.01, 0.03]",
        "nmpc.disturbance_observer=null"])
    case = make_case(literal, mass=60, height=1.55, cycle_time=1.5, trajectory=4,
                     control_step=literal.simulate.control_step)
    run = simulate(case, NmpcController.from_config(literal, kernels), kernels)
    assert run.outcome == "ok"
    T_R = np.vstack([np.zeros(3), run.series["T_R"]])
    du = np.abs(np.diff(T_R, axis=0))
    assert du.max() <= paper_cfg.nmpc.du_max + 1e-9
    assert np.sum(du > paper_cfg.nmpc.du_max - 1e-6) > 10
    assert np.all(run.series["solver_status"] == 0)


def test_without_a_compiler_the_solver_runs_interpreted_with_a_warning(monkeypatch, problem):
    monkeypatch.setattr(cbuild, "find_compiler", lambda: None)  # what compile_functions asks
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        k = kernels_mod.load_kernels.__wrapped__(4, 3, 3, "auto")
    assert k.mode == "interpreted"
    with pytest.raises(cbuild.CompilerMissing):
        kernels_mod.load_kernels.__wrapped__(4, 3, 3, "compiled")
    res = GaussNewtonSolver(problem, k).solve(np.r_[np.radians([80, 40, -50]), 0, 0, 0],
                                              np.zeros(3), np.full(3, 10.0), np.full(3, 12.0))
    assert res.success


STATES = Path(__file__).parent / "data" / "nmpc_states.npz"


def _recorded_solvers(cfg, kernels, d):
    """One solver per recorded (control step, body), with the robot its run had."""
    solvers = {}
    for h, (mass, height) in zip(d["h"], d["body"], strict=True):
        key = (float(h), float(mass), float(height))
        if key not in solvers:
            case = make_case(cfg, mass=mass, height=height, cycle_time=1.25, trajectory=3,
                             control_step=h)
            solvers[key] = GaussNewtonSolver(NmpcProblem.from_config(cfg, case.robot, h), kernels)
    return [solvers[(float(h), float(m), float(ht))] for h, (m, ht) in zip(d["h"], d["body"], strict=True)]


def test_the_solver_gives_the_recorded_solutions(paper_cfg, kernels):
    """The solves of four closed-loop runs (tests/make_nmpc_fixture.py: every third of the
    unseen case's, every one of three hard runs at 2, 4 and 8 ms with up to 3× the
    disturbance and 6° offsets),
    recorded with the solver whose Jacobian was CasADi's forward mode through the whole
    prediction, re-solved from the same step buffer and warm start: the first move within
    1e-9 N·m (the bound a faster solver is held to; the Jacobians differ in their last
    bits only, and the solve stops at steps below tol = 1e-10, so what is left is
    rounding: 2e-13 to 6e-13 N·m measured), in as many iterations on average."""
    d = np.load(STATES)
    active = np.any(np.isclose(np.abs(d["z"]), paper_cfg.nmpc.du_max, rtol=0, atol=1e-9), axis=1)
    assert len(d["u0"]) > 1000 and active.sum() > 300  # the move bound acts on many of them
    diff, iters = [], []
    for i, solver in enumerate(_recorded_solvers(paper_cfg, kernels, d)):
        res = solver.resolve(d["step"][i], d["z0"][i])
        assert res.success, (i, res.status_name)
        diff.append(np.max(np.abs(res.u - d["u0"][i])))
        iters.append(res.iterations)
    assert max(diff) <= 1e-9, (int(np.argmax(diff)), max(diff))
    assert abs(np.mean(iters) - np.mean(d["iterations"])) < 0.02 * np.mean(d["iterations"])


def test_recorded_states_against_ipopt(paper_cfg, kernels):
    """Bound-active and interior states of the recorded runs: the first move within
    1e-6 N·m of IPOPT's (tol 1e-12), as for the sampled states above."""
    d = np.load(STATES)
    solvers = _recorded_solvers(paper_cfg, kernels, d)
    active = np.any(np.isclose(np.abs(d["z"]), paper_cfg.nmpc.du_max, rtol=0, atol=1e-9), axis=1)
    picks = [*np.flatnonzero(active)[::60][:8], *np.flatnonzero(~active)[::200][:8]]
    for i in picks:
        gn = solvers[i]
        step = NMPC_STEP.views(d["step"][i])
        res = gn.resolve(d["step"][i], d["z0"][i])
        ip = IpoptSolver(gn.problem).solve(step["x0"], step["uprev"], step["tint"], step["tintd"],
                                           step["tpred"] - step["tint"], ta=step["ta"])
        np.testing.assert_allclose(res.u, ip.u, atol=1e-6)


@pytest.mark.parametrize("P, M", [(3, 3), (5, 2)])  # (5, 2): inputs held past the control horizon
def test_residual_and_jacobians_against_casadi_forward_mode(P, M):
    """The residual is the prediction's to the last bit (the same operations), and the
    Jacobians by forward sensitivity through the RK4 (the NMPC's ∂r/∂z and the observer's
    G = ∂x_pred/∂d) equal CasADi's forward mode through the whole expression to rounding
    (1e-13 of the largest entry: two orders of evaluation of the same derivative), with
    and without a torque lag, and a central difference to its truncation (1e-6)."""
    import casadi as ca

    from exo.nmpc.problem import (
        build_nmpc_observer,
        build_nmpc_residual,
        nmpc_syms,
        predict_expr,
        residual_expr,
    )

    args = nmpc_syms(M)
    r = residual_expr(*args, M=M, P=P)
    ad = ca.Function("ad", list(args), [r, ca.jacobian(r, args[0])])
    rj = build_nmpc_residual(P, M)
    rng = np.random.default_rng(5)
    pr = slender_robot((2.0, 3.0, 4.0), (0.42, 0.45, 0.5), (0.5, 0.5, 0.5)).vector()
    for trial in range(6):
        lag = np.zeros(6) if trial < 3 else rng.uniform(0.0, 0.6, 6)
        a = [rng.uniform(-5, 5, 3 * M), np.r_[np.radians([75, 70, -90]) + rng.normal(0, 0.3, 3),
                                          rng.normal(0, 1, 3)],
             rng.normal(0, 40, 3), rng.normal(0, 30, 3), rng.normal(0, 1, 6), 0.002 * (1 + trial % 4),
             pr, np.sqrt(1e5 * np.array([1, 1, 1, .05, .05, .05])), 0.01, rng.normal(0, 20, 3), lag]
        r0, J0 = (np.array(v) for v in ad(*a))
        r1, J1 = (np.array(v) for v in rj(*a))
        np.testing.assert_array_equal(r1, r0)
        assert np.max(np.abs(J1 - J0)) <= 1e-13 * np.max(np.abs(J0))
        fd = np.zeros_like(J1)
        for k in range(3 * M):
            e = np.zeros(3 * M)
            e[k] = 1e-5
            fd[:, k] = (np.array(rj(a[0] + e, *a[1:])[0]) - np.array(rj(a[0] - e, *a[1:])[0])).ravel() / 2e-5
        assert np.max(np.abs(fd - J1)) <= 1e-6 * np.max(np.abs(J1))

    # the observer's G against CasADi's forward mode through its RK4 step
    xp, dh = ca.SX.sym("xp", 6), ca.SX.sym("dh", 3)
    up, tp, h, p = ca.SX.sym("up", 3), ca.SX.sym("tp", 3), ca.SX.sym("h"), ca.SX.sym("p", 12)
    xpred = predict_expr(dh, xp, up + tp, ca.DM.zeros(3), h, p, M=1, P=1)[0]
    G_ad = ca.Function("g", [xp, up, tp, dh, h, p], [xpred, ca.jacobian(xpred, dh)])
    ob = build_nmpc_observer()
    for _ in range(4):
        x = np.r_[np.radians([75, 70, -90]) + rng.normal(0, 0.3, 3), rng.normal(0, 1, 3)]
        u, t, d = rng.normal(0, 40, 3), rng.normal(0, 30, 3), rng.normal(0, 5, 3)
        xp_ad, g_ad = (np.array(v) for v in G_ad(x, u, t, d, 0.004, pr))
        _, xp_ob, g_ob = (np.array(v) for v in ob(x, u, t, d, x, 0.004, pr, 0.1, np.ones(6), np.ones(3)))
        np.testing.assert_array_equal(xp_ob, xp_ad)
        assert np.max(np.abs(g_ob - g_ad)) <= 1e-13 * np.max(np.abs(g_ad))


@pytest.mark.parametrize("config, overrides", [
    ("configs/paper.yaml", []),
    ("configs/realistic.yaml", ["nmpc.actuator_model=none"]),
    ("configs/realistic.yaml", ["nmpc.actuator_model=delay"]),
    ("configs/realistic.yaml", ["nmpc.actuator_model=lag+delay"]),
    # the coupled expert there needs 40 ms for 2 steps of delay at the data's 8 ms step
    ("configs/realistic.yaml", ["nmpc.actuator_model=lag+delay",
                                "world.actuation.torque_limit=[40.0, 60.0, 80.0]",
                                "world.actuation.delay_steps=2", "coupled.horizon=0.04"]),
])
def test_the_resolved_nmpc_is_the_configs_problem(config, overrides):
    """NmpcSpec (the NMPC resolved once) gives, for a robot and a step, the problem the
    config's fields say, each written out here from the schema: the nmpc section's numbers,
    the move weight scaled to the step, the lever arms, and what it knows of the actuation
    (none in the ideal world or with ``none``; the world's delay and limit with ``delay``;
    and the nominal lag's exp(−h/τ), (τ/h)(1 − e) with ``lag+delay``)."""
    from exo.config.schema import ExoConfig
    from exo.nmpc.problem import NmpcSpec

    cfg: ExoConfig = load_config(config, overrides)
    robot, h = slender_robot((2.5, 3.5, 5.0), (0.43, 0.43, 0.5), (0.5,) * 3), 0.004
    got = NmpcSpec.from_config(cfg).problem(robot, h)
    n, w = cfg.nmpc, cfg.world
    r2 = n.r2 if n.reference_step in (None, h) else n.r2 * h / n.reference_step
    want = dict(robot=robot, control_step=h, prediction_horizon=n.prediction_horizon,
                control_horizon=n.control_horizon, r1_diag=tuple(n.r1_diag), r2=r2,
                du_max=n.du_max, c1=tuple(n.c1), c2=tuple(n.c2),
                lever_arm=tuple(cfg.straps.lever_arm), cost_scale=n.cost_scale, tol=n.tol,
                max_iter=n.max_iter, observer=n.disturbance_observer)
    if w is not None and n.actuator_model != "none":
        lim = w.actuation.torque_limit
        want |= {"delay_steps": w.actuation.delay_steps,
                 "torque_limit": None if lim is None else tuple(lim)}
        if n.actuator_model == "lag+delay":
            tau = [p[0] if kind in ("fixed", "normal") else 0.5 * (p[0] + p[1])
                   for kind, *p in w.actuation.lag]
            e = [np.exp(-h / t) if t > 0 else 0.0 for t in tau]
            beta = [t / h * (1 - ei) if t > 0 else 0.0 for t, ei in zip(tau, e, strict=True)]
            want["lag"] = tuple(float(v) for v in (*e, *beta))
    assert got == NmpcProblem(**want)
    assert got == NmpcProblem.from_config(cfg, robot, h)
