"""The paper's NMPC as a controller: :class:`NmpcController` holds the solver
(:mod:`exo.nmpc.solver`), its disturbance observer and the move bound, resets them per
case and steps them per observation; compiled, it is one node of the loop in C."""

from __future__ import annotations

from collections import deque

import numpy as np

from exo.config.registry import BuildInputs
from exo.config.schema import ExoConfig
from exo.model.world import ActuatorModel
from exo.native.compiled_loop import Builder, ptr
from exo.nmpc.kernels import Kernels, kernels_of
from exo.nmpc.observer import check_detectable
from exo.nmpc.problem import NmpcSpec
from exo.nmpc.result import SolveResult
from exo.nmpc.solver import GaussNewtonSolver
from exo.sim.case import SimCase
from exo.sim.protocol import Observation


class NmpcController:
    """The NMPC expert behind the controller interface."""

    name = "nmpc"
    last_parts = None  # no split of T_R
    learns_applied = True  # step(obs, applied=): what the robot got, when not its own output

    def __init__(self, spec: NmpcSpec, kernels: Kernels | None = None):
        self.spec = spec
        self.kernels = kernels or kernels_of(spec)
        self.solver: GaussNewtonSolver | None = None
        self.last_solve: SolveResult | None = None
        self._t_last: float | None = None  # when the last solve ran (the observer's step)
        self.actuator: ActuatorModel | None = None

    @classmethod
    def from_config(cls, cfg: ExoConfig, kernels: Kernels | None = None) -> NmpcController:
        """The NMPC of a resolved config (its :class:`~exo.nmpc.problem.NmpcSpec`)."""
        return cls(NmpcSpec.from_config(cfg), kernels)

    def reset(self, case: SimCase) -> None:
        """Ready for a run of ``case``; a new problem (another robot or step) gets its own
        solver, and an observer whose disturbance is not detectable for it is refused in one
        line before the run's first step."""
        problem = self.spec.problem(case.robot, case.control_step)
        if self.solver is None or self.solver.problem != problem:
            obs = self.spec.nmpc.disturbance_observer
            if obs is not None:  # the rank does not depend on the posture: standing will do
                check_detectable(obs, self.kernels, case.robot, np.array([np.pi / 2, 0.0, 0.0]),
                                 case.control_step)
            self.solver = GaussNewtonSolver(problem, self.kernels)
        self.solver.reset()
        self.last_solve = None
        self._t_last = None
        self.actuator = None  # what it knows of a lag and a delay (nmpc.actuator_model)
        if problem.delay_steps > 0 or any(problem.lag) or problem.torque_limit is not None:
            self.actuator = ActuatorModel(problem.lag[0:3], problem.lag[3:6],
                                          problem.delay_steps, problem.torque_limit)

    def cold_start(self) -> None:
        """Forget the warm start: the next solve starts from zero moves, as after
        :meth:`reset` (for a fallback whose last solve dates from long ago)."""
        self.solver.reset()

    def native_node(self, b: Builder):
        """Its node in the compiled loop: its solver's buffers, its estimator's, what it
        knows of the actuator (None: no compiled solver of the loop's own library, whose
        buffers are laid out for its horizons, EXO_NZ)."""
        sol = self.solver
        if sol is None or not sol.compiled or sol.kernels.library != b.library:
            return None
        c = b.new("nmpc")
        am, model = self.actuator, None
        if am is not None:  # e, β, limit, applied, the delay line (csrc/loop.c)
            lim = np.zeros(3) if am.limit is None else np.broadcast_to(am.limit, 3)
            model = np.concatenate([am.e, am.beta, lim, am.applied, *am.line]).astype(float)
            assert len(am.line) == am.delay + 1
            b.keep.append(model)
            c.am, c.am_delay, c.am_has_limit = ptr(model), am.delay, int(am.limit is not None)
        c.stat, c.step, c.z, c.nout = (ptr(x) for x in sol.native_buffers())
        est = sol.estimator
        c.ob = None if est is None else ptr(est.buffer)
        c.recorded = int(bool(est is not None and est.recorded))
        c.last_k = -2  # reset: no step yet

        def sync(steps: int, h: float) -> None:  # what it keeps besides the buffers
            if est is not None:
                est.recorded = bool(c.recorded)
            if c.last_k >= 0:  # the time of its last step, as its Python step records it
                self._t_last = float(c.last_k) * h
            if model is not None:
                am.applied = model[9:12].copy()
                am.line = deque((model[12 + 3 * i:15 + 3 * i].copy() for i in range(am.delay + 1)),
                                maxlen=am.delay + 1)

        b.after(sync)
        return c

    def step(self, obs: Observation, applied: np.ndarray | None = None) -> np.ndarray:
        """``T_R(k)``; ``applied``: the torque the robot got over the last step when it is
        not ``obs.tr_prev`` (NMPC + PI: the base sees its own output there, the robot got
        the PI's torque too; the offset-free NMPC's estimate must learn from the latter)."""
        # the offset-free NMPC learns from the last step only if it ran it (not after a
        # fallback took over in between, not at a run's first step)
        h = self.solver.problem.control_step
        follows = self._t_last is not None and abs(obs.t - self._t_last - h) < 1e-6 * h
        self._t_last = obs.t
        ahead = None
        if self.actuator is not None:  # the torque the joints got, and will get, from what it sent
            sent = obs.tr_prev if applied is None else applied
            if follows:
                applied = self.actuator.advance(sent)
            else:  # a run's start (nothing sent: 0), or steps another controller sent (a
                # fallback's first call): the line and the joints taken at the last command
                self.actuator.reset(sent)
                applied = sent
            ahead = self.actuator.through_delay()
        self.last_solve = self.solver.solve(obs.vector[0:6], obs.tr_prev, obs.tint, obs.tintd,
                                            follows, applied, ahead)
        return self.last_solve.u

    def set_applied(self, u: np.ndarray) -> None:
        """Nothing to do: the NMPC reads the applied torque from the next observation."""

    def run_meta(self) -> dict:
        return {}


def build_nmpc(inp: BuildInputs) -> NmpcController:
    return NmpcController.from_config(inp.cfg, inp.kernels)
