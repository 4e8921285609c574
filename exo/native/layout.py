"""The one description of every buffer and struct that crosses the boundary to C.

The compiled solver (``csrc/gnsqp.c``) and the learned controllers (``csrc/policy.c``) take
flat ``double`` arrays.  Their layouts live here, once: Python fills them through named views
(:meth:`Layout.view`), and the C side reads them through ``#define``s written from the same
tables into the generated header (:func:`c_header`), so an offset is never typed twice.

The closed loop (``csrc/loop.c``) takes four structs: the same holds for them.  Each is a
:class:`CStruct`; its C ``typedef`` is written into the generated header
(:func:`c_structs`) and its ctypes twin built from the same fields (:meth:`CStruct.ctypes`),
and the loop's library reports every field's offset and every struct's size
(``exo_struct_layout``), which :func:`check_struct_layout` compares with ctypes' at load.
"""

from __future__ import annotations

import ctypes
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
step).  The networks' inputs are some of its fields (:data:`exo.config.names.INPUT_SETS`)."""

NMPC_STAT = Layout("stat", (
    ("h", 1), ("pr", 12), ("w", 6), ("r2s", 1), ("c1", 3), ("c2", 3), ("lever", 3),
    ("du_max", 1), ("tol", 1), ("max_iter", 1), ("lag", 6)))
"""The NMPC problem's constants: control step, robot parameters, √weights, C1, C2, lever
arms, the move bound, the SQP tolerance and iteration cap, and the torque lag's
coefficients (e, β) per joint (zeros: none; exo.model.world.lag_coefficients)."""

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
"""The offset-free NMPC's estimator (exo/nmpc/observer.py): the last state and T_int, the
estimate d̂, its constants (step gain, observed outputs, estimated joints, bound) and
whether this solve follows the last one (0: only record the state)."""

NMPC_OUT = Layout("out", (("u0", 3), ("iterations", 1), ("cost", 1), ("status", 1)))
"""The solve's result: the first input T_R(k), iterations, final cost, status."""

def coupled_layout(moves: int, delay: int) -> Layout:
    """The coupled NMPC's one buffer (``csrc/coupled.c``, exo/control/coupled.py): its
    constants, then its state (both engines step it through the same C call), then the
    observation in and the solve's result out.  ``moves`` and ``delay`` size the moves
    and the delay line."""
    return Layout("cpl", (
        # constants: the step, the move bound and the SQP's stop; which observer
        ("h", 1), ("du_max", 1), ("tol", 1), ("max_iter", 1), ("joint", 1), ("est", 1),
        # the disturbance estimate without the joint filter (exo/nmpc/observer.py's)
        ("gain", 1), ("wout", 6), ("jmask", 3), ("limit", 1),
        # the prediction's constants: robot, nominal person, straps, lag, weights
        ("pr", 12), ("ph", 12), ("strap", 6), ("lag", 6), ("wf", 3), ("rm", 1),
        # the actuator model (exo.model.world.ActuatorModel): on, limit on, e, β, limit
        ("am", 1), ("am_has_limit", 1), ("am_e", 3), ("am_beta", 3), ("am_limit", 3),
        # the joint filter's process and measurement noise, the person's step; the
        # person's steady-state filters (F, output row, gain per joint)
        ("Q", 18 * 18), ("R", 6), ("Fh", 9 * 9), ("hF", 27), ("hH", 9), ("hL", 9),
        # state: the last step's time, the last state and person, the joint filter, the
        # person's filter, the disturbance estimate, the delay line, the moves
        ("has_t", 1), ("t_last", 1), ("has_prev", 1), ("prev_x", 6), ("prev_hum", 9),
        ("jstarted", 1), ("s", 18), ("P", 18 * 18), ("hstarted", 1), ("hs", 9),
        ("dhat", 3), ("line", 3 * (delay + 1)), ("applied", 3), ("z", 3 * moves),
        # the last solve's problem: start, person, pending means, lagged torque, last T_R
        ("x0", 6), ("hum", 9), ("pre", 3 * max(delay, 1)), ("ta", 3), ("uprev", 3)))


CPL_OUT = Layout("cout", (("u", 3), ("iterations", 1), ("cost", 1), ("status", 1),
                          ("solve_time", 1)))
"""The coupled NMPC's step's result: T_R(k), the SQP's iterations, final cost and status,
the solve's time in seconds."""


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


# -- the closed loop's structs ----------------------------------------------------------

_SCALARS = {"int": ctypes.c_int, "double": ctypes.c_double}


@dataclass(frozen=True)
class CStruct:
    """A C struct described once: ``fields`` are ``(C type, name, count)``; a type ending
    in ``*`` is a pointer (a ``void *`` to ctypes, or a pointer to a struct of
    :data:`LOOP_STRUCTS`), a count above 0 an array, a type naming another struct of
    :data:`LOOP_STRUCTS` that struct embedded."""

    name: str
    fields: tuple[tuple[str, str, int], ...]
    doc: str = ""

    def c_typedef(self) -> str:
        """The C declaration (``typedef struct name name; struct name {...};``)."""
        lines = [f"typedef struct {self.name} {self.name};", f"struct {self.name} {{"]
        for ctype, name, count in self.fields:
            base, stars = ctype.rstrip("* "), ctype.count("*")
            lines.append(f"    {base} {'*' * stars}{name}{f'[{count}]' if count else ''};")
        return "\n".join([*(f"/* {line} */" for line in self.doc.splitlines()), *lines, "};"])

    def ctypes(self, built: dict[str, type]) -> type[ctypes.Structure]:
        """Its ctypes twin; ``built`` holds the twins of the structs it embeds or points to
        (itself included once made: a struct may point to its own kind)."""
        cls = type(self.name, (ctypes.Structure,), {})
        built[self.name] = cls
        out = []
        for ctype, name, count in self.fields:
            if ctype.endswith("*"):
                pointee = ctype[:-1].strip()
                t = ctypes.POINTER(built[pointee]) if pointee in built else ctypes.c_void_p
            else:
                t = _SCALARS[ctype] if ctype in _SCALARS else built[ctype]
            out.append((name, t * count if count else t))
        cls._fields_ = out
        return cls


FN = CStruct("exo_fn", (
    ("const double **", "arg", 0), ("double **", "res", 0), ("casadi_int *", "iw", 0),
    ("double *", "w", 0)),
    "One generated function with its argument and result pointers (set up by Python:\n"
    "exo.nmpc.kernels.CompiledCall), so the loop writes its inputs in place.")

CTL_KINDS = ("nmpc", "pi", "dnn", "hybrid", "guard", "labels", "coupled")
"""The node kinds of the controller tree (``EXO_CTL_<KIND>`` in C, the index here)."""

CTL = CStruct("exo_ctl", (
    ("int", "kind", 0),
    # the NMPC: its solver's buffers; ob NULL without the disturbance observer
    ("double *", "stat", 0), ("double *", "step", 0), ("double *", "z", 0),
    ("double *", "nout", 0), ("double *", "ob", 0),
    ("int", "recorded", 0),  # the observer holds a state to learn from
    ("int", "last_k", 0),  # the last step this NMPC ran (-2: none yet)
    # what it knows of the actuator (exo.model.world.ActuatorModel), am NULL: nothing: e[3],
    # beta[3], limit[3], applied[3], then the delay line, delay + 1 commands
    ("double *", "am", 0), ("int", "am_delay", 0), ("int", "am_has_limit", 0),
    # PI (base NULL: PI alone), the network, the hybrid
    ("exo_ctl *", "base", 0),
    ("double *", "par", 0), ("double *", "s", 0), ("double *", "O", 0),
    ("double *", "hout", 0),  # PI parameters, sum, base output, (T, O, P, I)
    ("double *", "prev", 0),  # the move bound's last output
    ("double", "rate", 0),  # the move bound, N·m per step
    ("int", "has_rate", 0),  # PI: the bound is on (numpy's prev + clip(T - prev))
    ("const int *", "sizes", 0), ("int", "n_layers", 0), ("const double *", "params", 0),
    ("double *", "x", 0), ("double *", "y", 0), ("double *", "work", 0),
    ("const long long *", "index", 0),  # the network's inputs in the observation
    ("int", "n_in", 0),
    # the guard
    ("exo_ctl *", "inner", 0), ("exo_ctl *", "fallback", 0), ("int", "guard_kind", 0),
    ("const double *", "gpar", 0), ("double", "glimit", 0), ("int", "fired", 0),
    ("int", "firing", 0),
    # the labeller
    ("exo_ctl *", "expert", 0), ("double *", "labels", 0),  # n x 3
    # the coupled NMPC: its step (csrc/coupled.c's exo_coupled_step, in its own library)
    # and its buffer (exo.native.layout.coupled_layout)
    ("void *", "cstep", 0), ("double *", "cbuf", 0), ("double", "h", 0),  # nout: CPL_OUT
    # the last step's diagnostics
    ("int", "solved", 0), ("int", "status", 0), ("int", "iterations", 0),
    ("double", "solve_time", 0), ("int", "has_parts", 0),
    ("double", "parts", 9)),  # O, P, I
    "A node of the controller tree: the NMPC, the PI, the network, the hybrid, the guard,\n"
    "the labeller, the coupled NMPC (kind EXO_CTL_*); each kind uses its own fields.")

REC_SERIES = ("theta_h", "dtheta_h", "theta_r", "dtheta_r", "T_int", "T_intd", "F_int", "F_intd",
              "T_R", "T_H", "d", "theta_ref", "O", "P", "I", "theta_r_s", "dtheta_r_s", "T_int_s",
              "T_applied", "T_intd_true")
"""The run's double series the loop fills (O, P, I NULL: no split; the ``_s`` ones,
T_applied and T_intd_true NULL: the ideal world)."""

REC = CStruct("exo_rec", (
    *(("double *", name, 0) for name in REC_SERIES),
    ("signed char *", "status", 0), ("short *", "iterations", 0),
    ("double *", "solve_time", 0), ("double *", "step_time", 0)),
    "Where the loop records a run: one pointer a series, n rows each.")

LOOP = CStruct("exo_loop", (
    ("int", "n", 0), ("int", "nc", 0), ("int", "nref", 0),
    ("const double *", "ref", 0),  # n x nc x nref
    ("double", "h", 0),
    ("double", "lo", 6), ("double", "hi", 6),  # human then robot joint limits
    ("double", "lever", 3),
    ("double", "consts", 3),  # the observation's (mass, height, control step)
    ("double *", "tint", 0), ("double *", "tintd", 0),
    ("double *", "tintd_true", 0),  # at t = 0 in; the last step's out
    ("exo_fn", "plant", 0),
    # the world (world 0: ideal)
    ("int", "world", 0), ("exo_fn", "sense", 0),
    ("const double *", "noise", 0),  # n x EXO_WS_NOISE_SIZE (the torque sensor's), NULL: none
    ("int", "delay", 0),
    ("double *", "queue", 0),  # 3 x delay, the commands in the delay line (oldest at head)
    ("int", "has_limit", 0), ("double", "tlim", 3), ("int", "free_joint", 3),
    ("double *", "applied", 0)),  # the torque on the joints: world_step's ta0
    "One run of the loop: its size, the reference, the plant, the world.")

LOOP_STRUCTS = (FN, CTL, REC, LOOP)
"""The loop's structs, in declaration order (a struct comes after those it embeds)."""


def c_structs() -> str:
    """The loop's structs and node kinds as C, and ``EXO_STRUCT_LAYOUT(F, S)``: ``F(struct,
    field)`` for every field and ``S(struct)`` for every struct, in order (the loop's
    ``exo_struct_layout`` reports ``offsetof`` and ``sizeof`` through it)."""
    kinds = [f"#define EXO_CTL_{k.upper()} {i}" for i, k in enumerate(CTL_KINDS)]
    entries = [f"F({st.name}, {name})" for st in LOOP_STRUCTS for _, name, _ in st.fields]
    entries += [f"S({st.name})" for st in LOOP_STRUCTS]
    return "\n".join([
        "#ifndef casadi_int", "#define casadi_int long long int", "#endif", *kinds,
        *(st.c_typedef() for st in LOOP_STRUCTS),
        "#define EXO_STRUCT_LAYOUT(F, S) " + " ".join(entries),
        f"#define EXO_STRUCT_LAYOUT_SIZE {len(entries)}"]) + "\n"


def loop_ctypes() -> dict[str, type[ctypes.Structure]]:
    """The ctypes twins of :data:`LOOP_STRUCTS`, by C name."""
    built: dict[str, type] = {}
    for st in LOOP_STRUCTS:
        st.ctypes(built)
    return built


def check_struct_layout(report, twins: dict[str, type[ctypes.Structure]]) -> None:
    """Compare the library's ``offsetof``/``sizeof`` (``report``: its
    ``exo_struct_layout``) with the ctypes twins'; a RuntimeError naming the first field
    that differs (a library built from other sources, another ABI)."""
    n = sum(len(st.fields) for st in LOOP_STRUCTS) + len(LOOP_STRUCTS)
    out = (ctypes.c_longlong * n)()
    got = report(out, n)
    if got != n:
        raise RuntimeError(f"the loop's library lays out {got} struct entries, exo {n}")
    expected = [getattr(twins[st.name], name).offset for st in LOOP_STRUCTS
                for _, name, _ in st.fields]
    expected += [ctypes.sizeof(twins[st.name]) for st in LOOP_STRUCTS]
    names = [f"{st.name}.{name}" for st in LOOP_STRUCTS for _, name, _ in st.fields]
    names += [f"sizeof({st.name})" for st in LOOP_STRUCTS]
    for name, a, b in zip(names, list(out), expected, strict=True):
        if a != b:
            raise RuntimeError(f"{name}: {a} bytes in the loop's library, {b} in exo's ctypes twin")
