"""The outcome of one solve: the status codes (the C solvers write the same numbers) and
:class:`SolveResult`, what the NMPC's solvers and the coupled expert return and the loop
records (status, iterations, time).  Light on purpose (numpy only): the loop's protocol
(:mod:`exo.sim.protocol`) names it."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

SOLVED, MAX_ITER, QP_FAILED, NONFINITE, LINESEARCH = range(5)
STATUS_NAMES = ("solved", "max_iter", "qp_failed", "nonfinite", "linesearch_failed")


@dataclass
class SolveResult:
    """Outcome of one NMPC solve: the first input ``u`` (= T_R(k)), N·m, and diagnostics."""

    u: np.ndarray
    status: int
    iterations: int
    solve_time: float  # s, wall time of the solve call
    cost: float
    z: np.ndarray = field(repr=False)

    @property
    def success(self) -> bool:
        return self.status == SOLVED

    @property
    def status_name(self) -> str:
        return STATUS_NAMES[self.status] if 0 <= self.status < len(STATUS_NAMES) else "unknown"
