"""Closed loop on a training condition (issue: 75 kg / 1.70 m, 3 s, no disturbance, 2 ms)."""

import dataclasses

import numpy as np
import pytest

from exo.hybrid.expert import NmpcController
from exo.hybrid.pi import PiOnBase
from exo.sim.case import make_case
from exo.sim.metrics import rms
from exo.sim.simulator import simulate


@pytest.fixture(scope="module")
def runs(paper_cfg, kernels):
    case = make_case(paper_cfg, mass=75, height=1.70, cycle_time=3.0, trajectory=0,
                     control_step=paper_cfg.simulate.control_step)
    return (simulate(case, NmpcController.from_config(paper_cfg, kernels), kernels),
            simulate(case, None, kernels))


def test_nmpc_tracks_the_desired_interaction_torque(runs):
    """RMS(T_int − T_intd) below 5 % of RMS(T_intd) at every joint (measured ≈ 1 %; a
    controller that did not track would sit near 100 %)."""
    run, _ = runs
    s = run.series
    assert run.outcome == "ok" and run.n_steps == 1500
    ratio = rms(s["T_int"] - s["T_intd"]) / rms(s["T_intd"])
    assert np.all(ratio < 0.05), ratio
    assert np.all(s["solver_status"] == 0)


def test_assistance_lowers_every_human_joint_torque(runs):
    run, alone = runs
    with_robot, without = rms(run.series["T_H"]), rms(alone.series["T_H"])
    assert np.all(with_robot < without), (with_robot, without)


def test_human_alone_follows_its_reference(runs):
    """Feedback linearisation with exact model: tracking error stays at integration
    error, far below a degree."""
    _, alone = runs
    err = np.degrees(np.abs(alone.series["theta_h"] - alone.series["theta_ref"]))
    assert err.max() < 0.05


def test_series_are_recorded_for_every_step(runs):
    run, _ = runs
    for key in ("t", "theta_h", "dtheta_h", "theta_r", "dtheta_r", "T_int", "T_intd", "F_int",
                "F_intd", "T_R", "T_H", "d", "solver_status", "solver_iterations",
                "solver_time"):
        arr = run.series[key]
        assert len(arr) == run.n_steps and np.all(np.isfinite(arr)), key
    np.testing.assert_allclose(run.series["F_int"] * [0.5, 0.4, 0.4], run.series["T_int"])


def test_disturbance_is_the_configured_signal(paper_cfg, kernels):
    """d(t) = 5 sin t + 0.2 sin(1000 t + π/2) recorded at t_k, closed form."""
    case = make_case(paper_cfg, mass=80, height=1.90, cycle_time=1.75, trajectory=25,
                     disturbance=True, control_step=paper_cfg.simulate.control_step)
    case = dataclasses.replace(case, duration=0.2)
    run = simulate(case, NmpcController.from_config(paper_cfg, kernels), kernels)
    t = run.series["t"]
    expect = 5 * np.sin(t) + 0.2 * np.sin(1000 * t + np.pi / 2)
    np.testing.assert_allclose(run.series["d"][:, 0], expect, atol=1e-12)


@pytest.mark.parametrize("with_nmpc", [True, False], ids=["nmpc+pi", "pi"])
def test_compiled_pi_baselines_are_the_interpreted_ones_bit_for_bit(paper_cfg, kernels, with_nmpc):
    """NMPC + PI and PI alone with the PI in C (policy.c's exo_pi_step) and as the
    interpreted CasADi law give the same run to the last bit (the same double operations
    in the same order), with anti-windup, saturation and the move bound all acting.  Only
    exact equality is a real check here: the closed loop amplifies a last-bit change into
    N·m within a second (a move bound rounded differently moved NMPC + PI's T_R by 4.5 N·m)."""
    gains = paper_cfg.hybrid.model_copy(update={"output_limit": 40.0})
    assert gains.anti_windup and gains.rate_limit is not None
    case = make_case(paper_cfg, mass=80, height=1.90, cycle_time=1.5, trajectory=3,
                     disturbance=True, control_step=paper_cfg.simulate.control_step)
    case = dataclasses.replace(case, duration=1.0)
    lever = paper_cfg.straps.lever_arm

    def run(compiled: bool):
        base = NmpcController.from_config(paper_cfg, kernels) if with_nmpc else None
        ctl = PiOnBase(base, gains, lever, compiled=compiled)
        assert ctl.compiled == compiled
        return simulate(case, ctl, kernels)

    fast, ref = run(True), run(False)
    assert fast.outcome == ref.outcome == "ok" and fast.n_steps == case.n_steps
    for key, val in ref.series.items():
        if key not in ("solver_time", "step_time"):
            np.testing.assert_array_equal(fast.series[key], val, err_msg=key)
    s = ref.series
    unbounded = np.clip(s["O"] + s["P"] + s["I"], -gains.output_limit, gains.output_limit)
    saturated = np.sum(np.abs(s["O"] + s["P"] + s["I"]) > gains.output_limit)
    bounded = np.sum(s["T_R"] != unbounded)  # the move bound changed T_R
    clamped = np.sum(np.abs(s["I"]) >= gains.integral_limit - 1e-9)
    # measured (of 1500 joint-steps): 930 / 190 / 600 with the NMPC, 585 / 14 / 786 alone
    assert saturated > 100 and bounded > 5 and clamped > 100, (saturated, bounded, clamped)
