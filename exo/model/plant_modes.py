"""How fast the coupled plant is, and the integration step that follows from it.

The plant (human + robot + straps + the human's brain and sensing lag, SPEC §4) is the
ODE ``ẋ = f(t, x, u)`` of :func:`exo.model.dynamics.coupled_rhs_expr`.  Linearised at a posture,
its Jacobian ``A = ∂f/∂x`` has eigenvalues ``λ``; classical RK4 with step ``Δt`` is stable
on a mode when ``|R(λΔt)| ≤ 1`` with ``R(z) = 1 + z + z²/2 + z³/6 + z⁴/24`` (on the real
axis down to ``z ≈ −2.785``).  The fastest mode is the strap damping acting on the robot's
light links, ``λ ≈ −B_s / I_R`` with ``I_R`` the robot's smallest effective inertia, so
the stable step shrinks with the robot's link lengths squared (a short body), with lighter
robot links and with stiffer, more damped straps.  :func:`integration_substep` therefore
derives the RK4 substep per case from ``λ_max``, with a margin, instead of fixing it.

This module sits below the simulator (which sizes every case's substep with it); the
closed loop's own stability, which needs the simulator and the NMPC, is
:mod:`exo.evaluate.stability`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import casadi as ca
import numpy as np

from exo.model.dynamics import N_STATE, build_coupled_rhs


@cache
def _rhs_jacobian() -> ca.Function:
    rhs = build_coupled_rhs()
    ins = rhs.mx_in()
    jac = ca.jacobian(rhs(*ins), ins[0])
    return ca.Function("coupled_rhs_jac", ins, [jac])


def rk4_amplification(z: np.ndarray) -> np.ndarray:
    """``|R(z)|`` of classical RK4 (the stability function of one step)."""
    z = np.asarray(z, complex)
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def rk4_stable_step(eigenvalues: np.ndarray) -> float:
    """Largest ``Δt`` with ``|R(λΔt)| ≤ 1`` for every eigenvalue with negative real part
    (bisection; RK4's region is star-shaped along each ray from the origin that it
    covers, so the set of stable steps on a ray is an interval)."""
    lam = np.asarray(eigenvalues, complex)
    lam = lam[lam.real < -1e-9]
    if lam.size == 0:
        return np.inf
    lo, hi = 0.0, 10.0 / float(np.max(np.abs(lam)))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.all(rk4_amplification(lam * mid) <= 1.0 + 1e-12):
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class PlantModes:
    """Eigenvalues of the linearised plant at a few postures and what they imply."""

    eigenvalues: np.ndarray  # all postures' eigenvalues, concatenated (complex)
    fastest: float  # max |λ|, 1/s
    stable_step: float  # largest stable RK4 step over every posture, s


def plant_modes(human_vec: np.ndarray, robot_vec: np.ndarray, strap: np.ndarray,
                brain: np.ndarray, tau_s: float, postures: np.ndarray) -> PlantModes:
    """Linearise the coupled plant at each posture ``q`` (rows of ``postures``, rad):
    human and robot at rest at ``q``, the reference standing still there, straps relaxed.

    The postures are not all equilibria (gravity pulls away from a squat), but the
    eigenvalues of the frozen Jacobian give the local time scales, which is what the
    integration step has to resolve.
    """
    jac = _rhs_jacobian()
    eig = []
    for q in np.atleast_2d(postures):
        x = np.zeros(N_STATE)
        x[0:3] = q
        x[6:9] = q
        ref = np.concatenate([q, np.zeros(6)])
        A = np.array(jac(x, 0.0, np.zeros(3), ref, human_vec, robot_vec, strap, brain,
                         tau_s, np.zeros(12)))
        eig.append(np.linalg.eigvals(A))
    lam = np.concatenate(eig)
    return PlantModes(lam, float(np.max(np.abs(lam))), rk4_stable_step(lam))


def integration_substep(modes: PlantModes, margin: float, max_substep: float) -> float:
    """The RK4 substep for a case: ``margin`` times the stable step, at most
    ``max_substep`` (which resolves the disturbance's 1000 rad/s term and the reference)."""
    return min(max_substep, margin * modes.stable_step)


def plant_calls_for(control_step: float, substeps: int, substep: float) -> int:
    """Plant calls per control step so that none of its ``substeps`` exceeds ``substep``."""
    return max(1, int(np.ceil(control_step / (substeps * substep) - 1e-9)))
