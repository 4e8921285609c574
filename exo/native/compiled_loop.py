"""The closed loop in C (``csrc/loop.c``): one foreign call per run.

:func:`prepare` describes a run that :func:`exo.sim.simulator.setup_run` has set up — the
plant's buffers, the world's sensors and actuator, the series to fill — and the controller's
tree (each node a C twin of a controller class of :mod:`exo.hybrid` or :mod:`exo.control`,
pointing at that controller's own buffers: its solver's, its network's, its PI sum and move
bound) to the loop's library, and :meth:`NativeRun.run` runs it. A controller class builds
its own node: ``native_node(builder)`` beside its class (:class:`Builder`; a subclass runs
in Python unless it defines one itself, since it may step otherwise), from its own buffers,
so this module reads no controller's insides and imports none of them. The controllers'
Python ``step`` is never called; their state lives in the buffers both engines share, so a
controller can go on in either.

What has no C twin returns None from :func:`prepare` and runs in Python: a controller
class the loop does not know, or an interpreted piece (no compiler, ``compiled=False``).
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, c_int

import numpy as np

from exo.native.layout import CTL_KINDS, LOOP_STRUCTS, REC_SERIES, check_struct_layout, loop_ctypes

_TWINS = loop_ctypes()  # the loop's structs, from their one description (exo.native.layout)
_Fn, _Ctl, _Rec, _Loop = (_TWINS[s.name] for s in LOOP_STRUCTS)
_CHECKED: set[str] = set()  # the library files whose struct layout matched the twins'


def _check_layout(kernels) -> None:
    """Once per library file: its structs' offsets and sizes are the ctypes twins' (a
    RuntimeError naming the first field that is not)."""
    key = kernels.library
    if key in _CHECKED:
        return
    fn = kernels.lib.exo_struct_layout
    fn.argtypes, fn.restype = [POINTER(ctypes.c_longlong), c_int], c_int
    check_struct_layout(fn, _TWINS)
    _CHECKED.add(key)


def _own(ctl, name: str):
    """``ctl``'s class's own ``name`` (not an inherited one: module doc), bound, or None."""
    return getattr(ctl, name) if name in type(ctl).__dict__ else None


def has_native(ctl) -> bool:
    """Whether ``ctl``'s class has a twin in the compiled loop (else it runs in Python)."""
    return _own(ctl, "native_node") is not None


def ptr(a: np.ndarray | None) -> int | None:
    """A buffer's address for a node's field (None: NULL)."""
    return None if a is None else a.ctypes.data


def fn(call) -> _Fn:
    """The ``exo_fn`` of a compiled call (:meth:`exo.nmpc.kernels.CompiledCall.native`)."""
    return _Fn(*call.native())


class Builder:
    """The C tree of a controller, built by the controllers themselves: each class with a
    twin has ``native_node(builder) -> node | None`` (None: a part of it has none, so the
    run stays in Python) and fills the node's fields from its own buffers; what it keeps
    besides buffers it takes back after the run through :meth:`after`.  The builder keeps
    every array a node points at alive."""

    def __init__(self, kernels):
        self.library = kernels.library  # the loop's library: an NMPC must solve with this one
        self.keep: list = []
        self._after: list = []

    def node(self, ctl) -> _Ctl | None:
        """The node of ``ctl`` (None: no C twin)."""
        build = _own(ctl, "native_node")
        return None if build is None else build(self)

    def new(self, kind: str) -> _Ctl:
        """A node of ``kind`` (one of :data:`exo.native.layout.CTL_KINDS`)."""
        c = _Ctl()
        c.kind = CTL_KINDS.index(kind)
        self.keep.append(c)
        return c

    @staticmethod
    def link(node: _Ctl):
        """A pointer to ``node`` for another node's field (base, inner, fallback, expert)."""
        return ctypes.pointer(node)

    def after(self, sync) -> None:
        """Call ``sync(steps, control_step)`` when the run is done (a controller's state
        that lives outside its buffers)."""
        self._after.append(sync)

    def finish(self, steps: int, control_step: float) -> None:
        """The run is done: every :meth:`after` callback, in order."""
        for sync in self._after:
            sync(steps, control_step)


class NativeRun:
    """A prepared run (:func:`prepare`)."""

    def __init__(self, state, root: _Ctl, builder: Builder):
        self.state, self.root, self.builder = state, root, builder
        case, rec = state.case, state.rec
        L = _Loop()
        L.n, L.nc = case.n_steps, case.plant_calls
        ref = np.ascontiguousarray(state.ref)
        L.nref, L.ref, L.h = ref.shape[2], ptr(ref), case.control_step
        L.lo[:], L.hi[:] = np.tile(case.lower, 2).tolist(), np.tile(case.upper, 2).tolist()
        L.lever[:], L.consts[:] = list(map(float, case.lever_arm)), state.consts.tolist()
        # the loop's own copies: T_int and T_intd at the step about to run
        self.tint, self.tintd = np.array(state.tint, float), np.array(state.tintd, float)
        self.tintd_true = np.array(state.tintd_true if state.tintd_true is not None
                                   else np.zeros(3), float)
        L.tint, L.tintd, L.tintd_true = ptr(self.tint), ptr(self.tintd), ptr(self.tintd_true)
        L.plant = fn(state.plant)
        keep = [ref]
        w = state.world
        if w is not None:
            L.world = 1
            L.sense = fn(w.sense_fn)
            if w.noise is not None:
                # the C loop reads one row of the sensor's noise input per step
                if w.noise.shape != (case.n_steps, w.sense_fn.arg["noise"].size):
                    raise RuntimeError(f"sensor noise of shape {w.noise.shape} for "
                                       f"{case.n_steps} steps")
                keep.append(np.ascontiguousarray(w.noise, float))
                L.noise = ptr(keep[-1])
            act = w.actuator
            L.delay = len(act.queue)
            queue = np.zeros(3 * max(L.delay, 1))
            keep.append(queue)
            L.queue = ptr(queue)
            lim = w.w.torque_limit
            L.has_limit = int(lim is not None)
            if lim is not None:
                L.tlim[:] = np.broadcast_to(np.asarray(lim, float), 3).tolist()
            free = act.free if act.free is not None else np.zeros(3, bool)
            L.free_joint[:] = [int(f) for f in free]
            L.applied = ptr(act.applied)
        r = _Rec()
        for name in REC_SERIES:
            if name in rec:
                setattr(r, name, ptr(rec[name]))
        r.status, r.iterations = ptr(rec["solver_status"]), ptr(rec["solver_iterations"])
        r.solve_time, r.step_time = ptr(rec["solver_time"]), ptr(rec["step_time"])
        self.loop, self.rec, self.keep = L, r, keep
        run = state.kernels.lib.exo_loop_run
        run.argtypes = [POINTER(_Loop), POINTER(_Ctl), POINTER(_Rec)]
        run.restype = c_int
        self._fn = run

    def run(self) -> int:
        """Run the loop; returns the steps it ran (see :func:`exo.sim.simulator.simulate`)."""
        k = int(self._fn(ctypes.byref(self.loop), ctypes.byref(self.root), ctypes.byref(self.rec)))
        self.builder.finish(k, self.state.case.control_step)
        return k


def prepare(state) -> NativeRun | None:
    """The compiled run of ``state`` (:class:`exo.sim.simulator.LoopState`), or None when its
    controller (or a part of it) has no C twin (module doc)."""
    if getattr(state.kernels.lib, "exo_loop_run", None) is None:
        return None
    _check_layout(state.kernels)
    builder = Builder(state.kernels)
    root = builder.node(state.controller)
    if root is None:
        return None
    return NativeRun(state, root, builder)
