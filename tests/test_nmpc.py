"""The NMPC expert against an independent solver (IPOPT) and its own constraints."""

import numpy as np
import pytest

import exo.kernels as kernels_mod
from exo.config import load_config
from exo.controllers import NmpcController
from exo.kernels import load_kernels
from exo.model import slender_robot, winter_human
from exo.nmpc import GaussNewtonSolver, IpoptSolver
from exo.nmpc_problem import NmpcProblem
from exo.simulator import make_case, simulate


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
    case = make_case(literal, mass=60, height=1.55, cycle_time=1.5, trajectory=4)
    run = simulate(case, NmpcController(literal, kernels), kernels)
    assert run.outcome == "ok"
    T_R = np.vstack([np.zeros(3), run.series["T_R"]])
    du = np.abs(np.diff(T_R, axis=0))
    assert du.max() <= paper_cfg.nmpc.du_max + 1e-9
    assert np.sum(du > paper_cfg.nmpc.du_max - 1e-6) > 10
    assert np.all(run.series["solver_status"] == 0)


def test_without_a_compiler_the_solver_runs_interpreted_with_a_warning(monkeypatch, problem):
    monkeypatch.setattr(kernels_mod, "find_compiler", lambda: None)
    with pytest.warns(RuntimeWarning, match="no C compiler"):
        k = kernels_mod.load_kernels.__wrapped__(4, 3, 3, "auto")
    assert k.mode == "interpreted"
    with pytest.raises(kernels_mod.CompilerMissing):
        kernels_mod.load_kernels.__wrapped__(4, 3, 3, "compiled")
    res = GaussNewtonSolver(problem, k).solve(np.r_[np.radians([80, 40, -50]), 0, 0, 0],
                                              np.zeros(3), np.full(3, 10.0), np.full(3, 12.0))
    assert res.success
