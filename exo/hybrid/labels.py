"""DAgger's expert labels: :class:`ExpertLabels` runs the learner while the expert (the paper's
NMPC or the coupled NMPC, ``dataset.expert``) labels every state the learner visits; the
compiled loop runs both as one node."""

from __future__ import annotations

import numpy as np

from exo.native.compiled_loop import Builder, ptr
from exo.nmpc.result import SolveResult
from exo.sim.case import SimCase
from exo.sim.protocol import Controller, Observation


class ExpertLabels:
    """DAgger's rollouts: the learner drives; at every state it visits the expert solves
    too, seeing the learner's last output as the previously applied torque, and its
    answer is kept in :attr:`labels` (row ``k`` for control step ``k``) but not applied.
    ``last_solve`` is the expert's, so the run records the label's solver status."""

    def __init__(self, learner: Controller, expert: Controller):
        self.learner, self.expert = learner, expert
        self.name = f"{learner.name} (labelled by {expert.name})"
        self.kernels = expert.kernels
        self.labels = np.zeros((0, 3))
        self.last_solve: SolveResult | None = None
        self._k = 0

    @property
    def last_parts(self):
        return self.learner.last_parts

    def reset(self, case: SimCase) -> None:
        self.learner.reset(case)
        self.expert.reset(case)
        self.labels = np.full((case.n_steps, 3), np.nan)
        self._k = 0

    def step(self, obs: Observation) -> np.ndarray:
        self.labels[self._k] = self.expert.step(obs)
        self.last_solve = self.expert.last_solve
        self._k += 1
        return self.learner.step(obs)

    def set_applied(self, u: np.ndarray) -> None:
        self.learner.set_applied(u)

    def run_meta(self) -> dict:
        return {}  # a labelled rollout records its labels, not the learner's diagnostics

    def native_node(self, b: Builder):
        """Its node in the compiled loop: the learner's and the expert's, the labels."""
        inner, expert = b.node(self.learner), b.node(self.expert)
        if inner is None or expert is None:
            return None
        c = b.new("labels")
        c.inner, c.expert = b.link(inner), b.link(expert)
        c.labels = ptr(self.labels)
        c.has_parts = inner.has_parts

        def sync(steps: int, h: float) -> None:
            self._k = steps

        b.after(sync)
        return c
