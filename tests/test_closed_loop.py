"""Closed loop on a training condition (issue: 75 kg / 1.70 m, 3 s, no disturbance, 2 ms)."""

import dataclasses

import numpy as np
import pytest

from exo.controllers import NmpcController
from exo.metrics import rms
from exo.simulator import make_case, simulate


@pytest.fixture(scope="module")
def runs(paper_cfg, kernels):
    case = make_case(paper_cfg, mass=75, height=1.70, cycle_time=3.0, trajectory=0)
    return (simulate(case, NmpcController(paper_cfg, kernels), kernels),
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
                     disturbance=True)
    case = dataclasses.replace(case, duration=0.2)
    run = simulate(case, NmpcController(paper_cfg, kernels), kernels)
    t = run.series["t"]
    expect = 5 * np.sin(t) + 0.2 * np.sin(1000 * t + np.pi / 2)
    np.testing.assert_allclose(run.series["d"][:, 0], expect, atol=1e-12)
