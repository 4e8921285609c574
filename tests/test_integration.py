"""The plant's integration against an independent stiff reference (SPEC §6).

The closed loop runs with the NMPC on the per-case RK4 step; the torques it applied are
then replayed open loop through CVODES (CasADi's ``integrator``, BDF with Newton, relative
and absolute tolerance 1e-11) on the same ODE, with the reference as a CasADi expression
of time, so that both integrate exactly the same equations with the same piecewise-
constant input.  Any difference is integration error.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from exo.hybrid.expert import NmpcController
from exo.model.dynamics import build_coupled_rhs
from exo.model.plant_modes import rk4_amplification, rk4_stable_step
from exo.sim.case import make_case
from exo.sim.simulator import simulate

# height (m), BMI: the corners and the centre of the population (SPEC §9)
BODIES = [(1.45, 18.0), (1.45, 35.0), (2.00, 18.0), (2.00, 35.0), (1.75, 24.0)]


def cvodes_replay(case, T_R: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """States at every control step's start from CVODES, ``T_R`` held over each step.

    One integration per control step (local time ``τ ∈ [0, h]``, the step's start ``t_k``
    and ``T_R`` as parameters), so that CVODES restarts at every jump of the input instead
    of carrying its BDF history across it."""
    rhs = build_coupled_rhs()
    x, tau, tk, u = ca.SX.sym("x", 15), ca.SX.sym("tau"), ca.SX.sym("tk"), ca.SX.sym("u", 3)
    t = tk + tau
    ode = rhs(x, t, u, case.trajectory.symbolic(t), case.human.vector(), case.robot.vector(),
              case.strap, case.brain, case.sensing_delay, case.dist)
    F = ca.integrator("ref", "cvodes", {"x": x, "t": tau, "p": ca.vertcat(tk, u), "ode": ode},
                      0.0, case.control_step,
                      {"abstol": 1e-11, "reltol": 1e-11, "max_num_steps": 100000})
    out = [np.asarray(x0, float)]
    for k in range(len(T_R) - 1):
        p = np.concatenate([[k * case.control_step], T_R[k]])
        out.append(np.array(F(x0=out[-1], p=p)["xf"]).ravel())
    return np.vstack(out)


@pytest.mark.parametrize("height,bmi", BODIES)
def test_rk4_plant_matches_cvodes_over_a_squat(smoke_cfg, kernels, height, bmi):
    """max |θ error| (human and robot, every joint, every step of a 1.25 s squat with the
    disturbance on) below 1e-4 rad.

    Why this bound: 1e-4 rad (0.006°) is invisible in any figure (the robot lags the human
    by 3–14° in these runs) and is the issue's target; RK4's global error at the chosen
    substeps (≤ 0.25 ms) measures 1e-8 rad here, and CVODES at 1e-11 is below that, so the
    bound has four orders of headroom and still catches an unstable or wrong step.  The
    old fixed 0.5 ms substep with a one-substep delayed felt torque diverges outright at
    the short corners."""
    case = make_case(smoke_cfg, mass=bmi * height**2, height=height, cycle_time=1.25,
                     trajectory=3, disturbance=True, control_step=smoke_cfg.simulate.control_step)
    run = simulate(case, NmpcController.from_config(smoke_cfg, kernels), kernels)
    assert run.outcome == "ok", run.reason
    s = run.series
    tint0 = case.strap[0:3] * (s["theta_h"][0] - s["theta_r"][0])
    x0 = np.concatenate([s["theta_h"][0], s["dtheta_h"][0], s["theta_r"][0],
                         s["dtheta_r"][0], tint0])
    ref = cvodes_replay(case, s["T_R"], x0)
    err_h = np.abs(ref[:, 0:3] - s["theta_h"]).max()
    err_r = np.abs(ref[:, 6:9] - s["theta_r"]).max()
    assert max(err_h, err_r) < 1e-4, (err_h, err_r, case.plant_calls)


def test_rk4_stable_step_on_the_real_axis():
    """RK4's stability interval on the negative real axis ends at z ≈ −2.7853 (the real
    root of |R(z)| = 1, a textbook value, e.g. Hairer & Wanner II, Fig. IV.2.1)."""
    dt = rk4_stable_step(np.array([-1000.0]))
    assert dt * 1000 == pytest.approx(2.7853, abs=1e-4)
    assert rk4_amplification(np.array([-1000.0 * dt]))[0] == pytest.approx(1.0, abs=1e-9)


def test_substep_follows_the_fastest_mode(smoke_cfg):
    """A shorter body has lighter-inertia robot links (rods scaled with the human's), so
    a faster strap mode and a shorter substep; every substep sits within the margin of
    RK4's stability limit."""
    short = make_case(smoke_cfg, mass=38, height=1.45, cycle_time=1.25, trajectory=0,
                      control_step=smoke_cfg.simulate.control_step)
    tall = make_case(smoke_cfg, mass=140, height=2.0, cycle_time=1.25, trajectory=0,
                     control_step=smoke_cfg.simulate.control_step)
    assert short.fastest_mode > tall.fastest_mode
    assert short.substep < tall.substep
    for case in (short, tall):
        assert case.substep * case.fastest_mode <= 2.7853 * smoke_cfg.simulation.stability_margin


def test_the_loop_check_covers_a_sampled_population_by_its_extremes():
    """Few conditions: all of them; a sampled population: per step the lightest, heaviest,
    shortest, tallest and extreme-BMI bodies."""
    from exo.evaluate.stability import extreme_conditions

    rng = np.random.default_rng(0)
    few = [(float(m), 1.7, 0.002) for m in range(50, 77)]
    assert extreme_conditions(few, 40) == sorted(few)
    many = [(float(rng.uniform(38, 140)), float(rng.uniform(1.45, 2.0)), h)
            for h in (0.002, 0.008) for _ in range(1500)]
    picked = extreme_conditions(many, 40)
    assert len(picked) <= 12
    for h in (0.002, 0.008):
        group = [c for c in many if c[2] == h]
        for key in (lambda c: c[0], lambda c: c[1], lambda c: c[0] / c[1] ** 2):
            assert min(group, key=key) in picked and max(group, key=key) in picked
