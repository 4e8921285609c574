"""What every controller is to the loops that run it: the :class:`Controller` protocol and
the :class:`Observation` it sees (a solver step's :class:`~exo.nmpc.result.SolveResult`
is :mod:`exo.nmpc.result`'s).

Light on purpose (numpy and the buffer layouts only): the simulator, the compiled loop and
every controller (:mod:`exo.hybrid`, the modules of :mod:`exo.control`) import
it; it imports none of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from exo.native.layout import OBS
from exo.nmpc.result import SolveResult

_THETA, _DTHETA, _TINT, _TINTD, _TR_PREV = (OBS.slice(f) for f, _ in OBS.fields[:5])


@dataclass(frozen=True)
class Observation:
    """What a controller sees at ``t``: the robot's state and the interaction torques.

    ``vector`` packs the fields of :data:`~exo.native.layout.OBS` — ``(θ_R, θ̇_R, T_int, T_intd,
    T_R_prev, (mass, height), control step)``, 18 values — in one contiguous array, as a
    sensor layer would hand it over (the last three are the fitted subject's and the
    controller's constants); the named fields are views into it.  Build one with
    :meth:`make`.
    """

    t: float
    vector: np.ndarray
    fint: np.ndarray
    fintd: np.ndarray

    @classmethod
    def make(cls, t, theta, dtheta, tint, tintd, tr_prev, lever_arm,
             body=(np.nan, np.nan), control_step=np.nan) -> Observation:
        vec = np.concatenate((theta, dtheta, tint, tintd, tr_prev, body, [control_step])
                             ).astype(float, copy=False)
        lever = np.asarray(lever_arm, float)
        return cls(float(t), vec, vec[6:9] / lever, vec[9:12] / lever)

    @property
    def theta(self) -> np.ndarray:
        return self.vector[_THETA]

    @property
    def dtheta(self) -> np.ndarray:
        return self.vector[_DTHETA]

    @property
    def tint(self) -> np.ndarray:
        return self.vector[_TINT]

    @property
    def tintd(self) -> np.ndarray:
        return self.vector[_TINTD]

    @property
    def tr_prev(self) -> np.ndarray:
        return self.vector[_TR_PREV]


class Controller(Protocol):
    """What :func:`exo.sim.simulator.simulate` and the controllers that wrap others (NMPC + PI, the guard,
    DAgger's labeller: :mod:`exo.hybrid`) need of a controller, and the diagnostics a
    run records."""

    name: str
    """How results name it."""
    kernels: Any
    """The loop's compiled functions it was built with (its NMPC's :class:`exo.nmpc.kernels.Kernels`),
    which a simulation without its own can share; None: it has none."""
    last_solve: SolveResult | None
    """The last step's NMPC solve (status, iterations, time), or None for no solver."""
    last_parts: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    """The last T_R's split (base, K_P part, K_I part) for PI controllers, else None (for
    the whole run: a controller that splits its output does so from its first step)."""

    def reset(self, case: Any) -> None:
        """Forget the last run; the next step is the first of a run of ``case`` (an
        :class:`exo.sim.case.SimCase`)."""
        ...

    def step(self, obs: Observation) -> np.ndarray:
        """``T_R(k)`` for this observation, N·m (3)."""
        ...

    def set_applied(self, u: np.ndarray) -> None:
        """This step applied ``u`` instead of the controller's own output (a wrapper's
        fallback did): whatever it keeps of its last output (its move bound) continues
        from ``u``."""
        ...

    def run_meta(self) -> dict:
        """What a run records of the controller besides its series (the guard: how often
        it fired, ``guard_fires``); usually empty."""
        ...
