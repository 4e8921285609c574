"""The feedforward baseline (exo/control/ff.py) against its closed form and the plant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from exo.control.ff import FfController, FfSection, smoothing
from exo.model.chain import Chain, winter_human
from exo.sim.protocol import Observation

POSE = np.radians([75.0, 40.0, -30.0])  # a held half squat: every gravity torque non-zero


class Held:
    """A reference that holds one posture (no motion): the person stands still."""

    cycle_time = 1.0

    def evaluate(self, t):
        n = len(np.atleast_1d(t))
        return np.tile(POSE, (n, 1)), np.zeros((n, 3)), np.zeros((n, 3))

    def key_postures(self):
        return np.tile(POSE, (3, 1))


@pytest.fixture(scope="module")
def held_case(smoke_cfg):
    from exo.sim.case import make_case

    case = make_case(smoke_cfg, mass=75.0, height=1.75, cycle_time=1.0, trajectory=0,
                     control_step=0.002)
    return dataclasses.replace(case, trajectory=Held(), duration=2.0)


def test_standing_still_it_is_gravity_feedforward_exactly(held_case):
    """At rest and in balance (θ̇ = 0, the straps already carrying T_int = −G_e, the last
    command the law's own) the observer sees nothing and T_R = G_R + G_e to rounding."""
    ctl = FfController(FfSection())
    ctl.reset(held_case)
    G_R = Chain(held_case.robot).G(POSE)
    G_e = Chain(winter_human(75.0, 1.75)).G(POSE)
    obs = Observation.make(0.0, POSE, np.zeros(3), -G_e, -G_e, G_R + G_e, held_case.lever_arm)
    for _ in range(3):
        np.testing.assert_allclose(ctl.step(obs), G_R + G_e, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ctl.dhat, 0.0, atol=1e-12)  # rounding of G_R + G_e − G_e − G_R


def test_with_the_person_still_the_straps_settle_at_the_desired_torque(held_case):
    """The closed loop on a person holding a half squat: T_int settles at T_intd = −G_e
    (the law's equilibrium); 2 s is many observer and filter time constants (32 ms, 8 ms),
    so what is left is the integrator's rounding, asserted within 1e-6 of |T_intd|."""
    from exo.config.registry import make_controller
    from exo.sim.simulator import simulate

    cfg_ctl = make_controller("ff", _cfg(), None)
    run = simulate(held_case, cfg_ctl)
    assert run.outcome == "ok"
    s = run.series
    tintd = s["T_intd"][-1]
    np.testing.assert_allclose(s["T_int"][-1], tintd, atol=1e-6 * np.max(np.abs(tintd)))
    G_e = Chain(winter_human(75.0, 1.75)).G(s["theta_r"][-1])
    np.testing.assert_allclose(tintd, -G_e, rtol=1e-9)


def _cfg():
    from conftest import SMOKE

    from exo.pipeline.load import load_config

    return load_config(SMOKE)


def test_the_observer_learns_a_constant_disturbance():
    """The joints' observer on its own: a constant torque the model lacks is learned at the
    first-order rate ℓ per step (ℓ = 1 − exp(−2π f h)), bounded by observer_limit."""
    from exo.sim.case import make_case

    case = make_case(_cfg(), mass=75.0, height=1.75, cycle_time=1.0, trajectory=0,
                     control_step=0.002)
    sec = FfSection(observer_hz=5.0, observer_limit=50.0)
    ctl = FfController(sec)
    ctl.reset(case)
    G_R = Chain(case.robot).G(POSE)
    d = np.array([3.0, -2.0, 80.0])  # the last one past the bound
    zero = np.zeros(3)
    ell = smoothing(5.0, 0.002)
    for k in range(1, 400):
        # the joints got G_R + d more than the model accounts for: tr_prev + T_int − G_R = d
        obs = Observation.make(0.002 * k, POSE, zero, zero, zero, G_R + d, case.lever_arm)
        ctl.step(obs)
        expect = np.clip(d * (1 - (1 - ell) ** k), -50.0, 50.0)
        np.testing.assert_allclose(ctl.dhat[:2], expect[:2], rtol=1e-9)
    assert ctl.dhat[2] == 50.0


def test_ff_is_registered_with_its_section():
    from exo.config import registry
    from exo.config.names import CONTROLLER_LABELS, EVALUATED

    assert registry.spec("ff").section_model is FfSection
    assert "ff" not in EVALUATED and CONTROLLER_LABELS["ff"] == "Feedforward"
