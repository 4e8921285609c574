"""A feedforward baseline (``ff``): what a hardware team deploys first.

The robot (SPEC §3, Eq. 1) is ``M_R(θ) θ̈ + C_R(θ, θ̇) θ̇ + G_R(θ) + d = T_R + T_int``, and the
assistance asked for is ``T_intd = −G_e(θ_R)`` (Eqs. 4–7).  The law

    T_R = G_R(θ_R) + G_e(θ_R) + κ (M_R(θ_R) θ̈̂ + C_R(θ_R, θ̇_R) θ̇_R) + d̂

feeds forward the robot's own gravity and the person's (``G_e = −T_intd``), the robot's
inertia and Coriolis torques at the measured velocity and a filtered acceleration (``κ``:
``ff.inertia``, 1 cancels them), and a disturbance estimate ``d̂`` from the robot's joints
(a disturbance observer: ``d = T_R + T_int − M_R θ̈̂ − C_R θ̇ − G_R`` from what was applied over
the last step, low-passed at ``ff.observer_hz``, bounded by ``ff.observer_limit``).  There is
no force loop through the straps: the interaction torque enters only the observer, and
with a perfect model and estimate the robot's equation reduces to ``T_int = T_intd``.

The acceleration is the backward difference of the measured velocity over the control step,
low-passed at ``ff.accel_hz`` (first order; ``ℓ = 1 − exp(−2π f h)``, as the offset-free
NMPC's observer).  Standing still (θ̇ = 0, no disturbance) the law is exactly
``T_R = G_R + G_e``, and the straps then carry ``T_int = −G_e``.
"""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import Field

from exo.config.registry import BuildInputs, ControllerSpec, register
from exo.config.section import NonNegFloat, PosFloat, Strict


class FfSection(Strict):
    """The feedforward baseline (``ff``)."""

    inertia: Annotated[float, Field(ge=0, le=1)] = 0.5
    """κ: the share of the robot's inertia and Coriolis torques fed forward (1: all)."""
    accel_hz: PosFloat = 20.0
    """Cutoff of the acceleration estimate's first-order low-pass, Hz."""
    observer_hz: NonNegFloat = 5.0
    """Bandwidth of the joints' disturbance observer, Hz (0: no observer)."""
    observer_limit: PosFloat = 50.0
    """|d̂| bound per joint, N·m."""


def smoothing(f_hz: float, h: float) -> float:
    """The first-order low-pass gain per step, ``1 − exp(−2π f h)`` (0 Hz: 0, nothing)."""
    return 1.0 - float(np.exp(-2.0 * np.pi * f_hz * h))


class FfController:
    """The feedforward baseline behind the controller interface (module doc)."""

    name = "ff"
    kernels = None
    last_solve = None
    last_parts = None

    def __init__(self, section: FfSection):
        self.section = section
        self._robot = None  # the case's exo.model.chain.Chain
        self.h = float("nan")
        self.accel = np.zeros(3)
        self.dhat = np.zeros(3)
        self._prev_v: np.ndarray | None = None
        self._la = self._ld = 0.0

    def reset(self, case) -> None:
        from exo.model.chain import Chain  # CasADi's: only when a run starts

        self._robot = Chain(case.robot)
        self.h = case.control_step
        self._la = smoothing(self.section.accel_hz, self.h)
        self._ld = smoothing(self.section.observer_hz, self.h)
        self.accel[:] = 0.0
        self.dhat[:] = 0.0
        self._prev_v = None

    def step(self, obs) -> np.ndarray:
        th, v = obs.theta, obs.dtheta
        if self._prev_v is not None:  # a run's first step has no difference yet
            self.accel += self._la * ((v - self._prev_v) / self.h - self.accel)
        self._prev_v = v.copy()
        robot, c = self._robot, self.section
        inertial = robot.M(th) @ self.accel + robot.C(th, v) @ v
        gravity = robot.G(th)
        if self._ld > 0.0:  # what the joints got over the last step beyond the model
            seen = obs.tr_prev + obs.tint - inertial - gravity
            self.dhat += self._ld * (seen - self.dhat)
            np.clip(self.dhat, -c.observer_limit, c.observer_limit, out=self.dhat)
        return gravity - obs.tintd + c.inertia * inertial + self.dhat

    def set_applied(self, u: np.ndarray) -> None:
        """Nothing to do: the observer reads the applied torque from the observation."""

    def run_meta(self) -> dict:
        return {}


def build(inp: BuildInputs) -> FfController:
    return FfController(inp.section("ff"))


register(ControllerSpec(
    "ff", "Feedforward", build, section="ff", section_model=FfSection,
    order=70, summary="gravity (robot's and person's), inertia and a disturbance observer"))
