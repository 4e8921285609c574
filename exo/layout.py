"""The one description of every buffer that crosses the boundary to C.

The compiled solver (``csrc/gnsqp.c``) and the learned controllers (``csrc/policy.c``) take
flat ``double`` arrays.  Their layouts live here, once: Python fills them through named views
(:meth:`Layout.view`), and the C side reads them through ``#define``s written from the same
tables into the generated header (:func:`c_header`), so an offset is never typed twice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Layout:
    """Named, contiguous fields of one flat buffer."""

    name: str
    fields: tuple[tuple[str, int], ...]

    def offset(self, field: str) -> int:
        off = 0
        for name, size in self.fields:
            if name == field:
                return off
            off += size
        raise KeyError(f"{self.name} has no field {field!r}")

    def size(self, field: str) -> int:
        return dict(self.fields)[field]

    @property
    def total(self) -> int:
        return sum(size for _, size in self.fields)

    def zeros(self) -> np.ndarray:
        return np.zeros(self.total)

    def slice(self, field: str) -> slice:
        off = self.offset(field)
        return slice(off, off + self.size(field))

    def view(self, buf: np.ndarray, field: str) -> np.ndarray:
        """The slice of ``buf`` holding ``field`` (a view: writing to it fills ``buf``)."""
        return buf[self.slice(field)]

    def views(self, buf: np.ndarray) -> dict[str, np.ndarray]:
        return {name: self.view(buf, name) for name, _ in self.fields}

    def c_defines(self) -> list[str]:
        tag = self.name.upper()
        lines = [f"#define EXO_{tag}_{name.upper()} {self.offset(name)}" for name, _ in self.fields]
        return [*lines, f"#define EXO_{tag}_SIZE {self.total}"]


OBS = Layout("obs", (("theta", 3), ("dtheta", 3), ("tint", 3), ("tintd", 3), ("tr_prev", 3),
                    ("body", 2), ("step", 1)))
"""A controller's observation vector: the robot's state, the interaction torques, the last
output, and the constants a fitted controller knows (subject mass and height, control
step).  The networks' inputs are some of its fields (:data:`exo.names.INPUT_SETS`)."""

NMPC_STAT = Layout("stat", (
    ("h", 1), ("pr", 12), ("w", 6), ("r2s", 1), ("c1", 3), ("c2", 3), ("lever", 3),
    ("du_max", 1), ("tol", 1), ("max_iter", 1), ("lag", 6)))
"""The NMPC problem's constants: control step, robot parameters, √weights, C1, C2, lever
arms, the move bound, the SQP tolerance and iteration cap, and the torque lag's
coefficients (e, β) per joint (zeros: none; exo.world.lag_coefficients)."""

NMPC_STEP = Layout("step", (("x0", 6), ("uprev", 3), ("tint", 3), ("tintd", 3), ("tpred", 3),
                            ("applied", 3), ("ta", 3)))
"""What changes every control step: robot state, previous T_R (the NMPC's own: its move
bound and cost are relative to it), measured and desired T_int, the torque the prediction
adds to T_R (T_int, plus the disturbance estimate of an offset-free NMPC) and the torque
the robot really got over the last step (the estimate's input: = the previous T_R unless a
wrapper, NMPC + PI, added to it, or a lag and a delay are between), and the torque on the
joints when the first move takes over (the lagged prediction's start; unused without a
lag)."""

NMPC_OBSERVER = Layout("observer", (
    ("xp", 6), ("tp", 3), ("dh", 3), ("gain", 1), ("wout", 6), ("jmask", 3), ("limit", 1),
    ("follows", 1)))
"""The offset-free NMPC's estimator (exo/observer.py): the last state and T_int, the
estimate d̂, its constants (step gain, observed outputs, estimated joints, bound) and
whether this solve follows the last one (0: only record the state)."""

NMPC_OUT = Layout("out", (("u0", 3), ("iterations", 1), ("cost", 1), ("status", 1)))
"""The solve's result: the first input T_R(k), iterations, final cost, status."""

PI_PAR = Layout("par", (
    ("kp", 1), ("ki", 1), ("integral_limit", 1), ("output_limit", 1), ("anti_windup", 1),
    ("lever", 3), ("rate_limit", 1)))
"""Eq. 10's PI law and the move bound (limits may be ``inf``; anti_windup 0 or 1)."""

HYBRID_OUT = Layout("hyb", (("T_R", 3), ("O", 3), ("P", 3), ("I", 3)))
"""One hybrid step's output: T_R and its DNN, K_P and K_I parts."""

LINE_SEARCH = {
    "LS_MAX_HALVINGS": 30,  # step halvings before the line search gives up
    "LS_ARMIJO": 2e-4,  # sufficient-decrease constant on ||r||²
    "LS_STALL_FACTOR": 1e3,  # a failed search with max|p| < this × tol counts as solved
    "LS_FREE_STEP": 1e-6,  # N·m: steps below this skip the line search
    "LS_FREE_DECREASE": 1e-11,  # so do steps whose predicted relative decrease is this small
}
"""Line-search constants of the Gauss–Newton SQP, shared by the C and Python iterations."""


def c_header(*layouts: Layout, constants: dict[str, float] | None = None) -> str:
    """``#define`` lines for the given layouts and constants."""
    lines = [line for lay in layouts for line in lay.c_defines()]
    lines += [f"#define {k} {v!r}" for k, v in (constants or {}).items()]
    return "\n".join(lines) + "\n"
