"""The closed loop in C (``csrc/loop.c``): one foreign call per run.

:func:`prepare` describes a run that :func:`exo.simulator.setup_run` has set up — the
plant's buffers, the world's sensors and actuator, the series to fill — and the
controller's tree (each node a C twin of a class of :mod:`exo.controllers`, pointing at
that controller's own buffers: its solver's, its network's, its PI sum and move bound)
to the loop's library, and :meth:`NativeRun.run` runs it.  A controller class says which
node it is by its ``native_kind`` (``nmpc``, ``pi``, ``dnn``, ``hybrid``, ``guard``,
``labels``; a subclass runs in Python unless it says so itself, since it may step
otherwise); this module reads those classes' buffers and imports none of them.  The
controllers' Python ``step`` is never called; their state lives in the buffers both engines share, so a
controller can go on in either.

What has no C twin returns None from :func:`prepare` and runs in Python: a controller
class the loop does not know, or an interpreted piece (no compiler, ``compiled=False``).
"""

from __future__ import annotations

import ctypes
from collections import deque
from ctypes import POINTER, Structure, c_double, c_int, c_void_p

import numpy as np

NMPC, PI, DNN, HYBRID, GUARD, LABELS = range(6)


class _Fn(Structure):
    _fields_ = [("arg", c_void_p), ("res", c_void_p), ("iw", c_void_p), ("w", c_void_p)]


class _Ctl(Structure):
    pass


_Ctl._fields_ = [
    ("kind", c_int),
    ("stat", c_void_p), ("step", c_void_p), ("z", c_void_p), ("nout", c_void_p), ("ob", c_void_p),
    ("recorded", c_int), ("last_k", c_int),
    ("am", c_void_p), ("am_delay", c_int), ("am_has_limit", c_int),
    ("base", POINTER(_Ctl)),
    ("par", c_void_p), ("s", c_void_p), ("O", c_void_p), ("hout", c_void_p), ("prev", c_void_p),
    ("rate", c_double), ("has_rate", c_int),
    ("sizes", c_void_p), ("n_layers", c_int), ("params", c_void_p),
    ("x", c_void_p), ("y", c_void_p), ("work", c_void_p),
    ("index", c_void_p), ("n_in", c_int),
    ("inner", POINTER(_Ctl)), ("fallback", POINTER(_Ctl)),
    ("guard_kind", c_int), ("gpar", c_void_p), ("glimit", c_double),
    ("fired", c_int), ("firing", c_int),
    ("expert", POINTER(_Ctl)), ("labels", c_void_p),
    ("solved", c_int), ("status", c_int), ("iterations", c_int), ("solve_time", c_double),
    ("has_parts", c_int), ("parts", c_double * 9),
]

_REC_FIELDS = ("theta_h", "dtheta_h", "theta_r", "dtheta_r", "T_int", "T_intd", "F_int", "F_intd",
               "T_R", "T_H", "d", "theta_ref", "O", "P", "I", "theta_r_s", "dtheta_r_s", "T_int_s",
               "T_applied", "T_intd_true")


class _Rec(Structure):
    _fields_ = [*((name, c_void_p) for name in _REC_FIELDS),
                ("status", c_void_p), ("iterations", c_void_p), ("solve_time", c_void_p),
                ("step_time", c_void_p)]


class _Loop(Structure):
    _fields_ = [
        ("n", c_int), ("nc", c_int), ("nref", c_int), ("ref", c_void_p), ("h", c_double),
        ("lo", c_double * 6), ("hi", c_double * 6), ("lever", c_double * 3),
        ("consts", c_double * 3),
        ("tint", c_void_p), ("tintd", c_void_p), ("tintd_true", c_void_p),
        ("plant", _Fn),
        ("world", c_int), ("sense", _Fn), ("noise", c_void_p), ("delay", c_int),
        ("queue", c_void_p), ("has_limit", c_int), ("tlim", c_double * 3),
        ("free_joint", c_int * 3), ("applied", c_void_p),
    ]


def _kind(ctl) -> str | None:
    """The class's own ``native_kind`` (not an inherited one: module doc)."""
    return type(ctl).__dict__.get("native_kind")


def _ptr(a: np.ndarray | None) -> int | None:
    return None if a is None else a.ctypes.data


def _fn(call) -> _Fn:
    return _Fn(ctypes.addressof(call._arg), ctypes.addressof(call._res), call._iw_p, call._w_p)


class _Builder:
    """The C tree of a controller; keeps every array it points at alive."""

    def __init__(self, lib):
        self.lib = lib  # the loop's library: an NMPC must solve with this one
        self.keep: list = []
        self.nmpcs: list = []  # (node, NmpcController)
        self.models: list = []  # (the C buffer, the ActuatorModel) of each NMPC that has one
        self.guard: tuple | None = None  # (node, GuardedController) when there is a guard
        self.labellers: list = []  # the ExpertLabels

    def node(self, ctl) -> _Ctl | None:
        """The node of ``ctl`` by its class's ``native_kind`` (None: no C twin)."""
        kind = _kind(ctl)
        build = {"nmpc": self._nmpc, "pi": self._pi, "dnn": self._learned,
                 "hybrid": self._learned, "guard": self._guard, "labels": self._labels}.get(kind)
        return None if build is None else build(ctl)

    def _new(self, kind: int) -> _Ctl:
        c = _Ctl()
        c.kind = kind
        self.keep.append(c)
        return c

    def _nmpc(self, ctl) -> _Ctl | None:
        sol = ctl.solver
        # the loop calls its own library's solver, built for its horizons (EXO_NZ): the
        # NMPC's buffers are laid out for its own kernels', so they must be the same library
        if sol is None or not sol.compiled or sol.kernels.lib._name != self.lib._name:
            return None
        c = self._new(NMPC)
        am = ctl.actuator
        if am is not None:  # e, β, limit, applied, the delay line (csrc/loop.c)
            lim = np.zeros(3) if am.limit is None else np.broadcast_to(am.limit, 3)
            buf = np.concatenate([am.e, am.beta, lim, am.applied, *am.line]).astype(float)
            assert len(am.line) == am.delay + 1
            self.keep.append(buf)
            c.am, c.am_delay, c.am_has_limit = _ptr(buf), am.delay, int(am.limit is not None)
            self.models.append((buf, am))
        c.stat, c.step, c.z, c.nout = (_ptr(b) for b in (sol._stat, sol._step, sol._z, sol._out))
        est = sol._est
        c.ob = None if est is None else _ptr(est.buffer)
        c.recorded = int(bool(est is not None and est.recorded))
        c.last_k = -2  # reset: no step yet
        self.nmpcs.append((c, ctl))
        return c

    def _pi(self, ctl) -> _Ctl | None:
        if not ctl.compiled:
            return None
        c = self._new(PI)
        if ctl.base is not None:
            base = self._nmpc(ctl.base) if _kind(ctl.base) == "nmpc" else None
            if base is None:
                return None
            c.base = ctypes.pointer(base)
        law = ctl._c
        c.par, c.s, c.O, c.hout = (_ptr(b) for b in (law.par, law.s, law.O, law.out))
        c.prev = _ptr(ctl.move_bound.prev)
        c.has_rate = int(ctl.move_bound.limit is not None)
        c.rate = float(ctl.move_bound.limit or 0.0)
        c.has_parts = 1
        return c

    def _network(self, c: _Ctl, ctl) -> None:
        cp = ctl.cpolicy
        c.sizes, c.n_layers, c.params = _ptr(cp.sizes), cp.n_layers, _ptr(cp.params)
        c.y, c.work = _ptr(cp.y), _ptr(cp.work)
        index = np.arange(ctl.n_in)[ctl.index] if isinstance(ctl.index, slice) else ctl.index
        index = np.ascontiguousarray(index, np.int64)
        x = np.zeros(len(index))
        self.keep += [index, x]
        c.index, c.n_in, c.x = _ptr(index), len(index), _ptr(x)
        c.prev = _ptr(ctl.move_bound.prev)

    def _learned(self, ctl) -> _Ctl | None:
        if ctl.cpolicy is None:
            return None
        if _kind(ctl) == "hybrid":
            c = self._new(HYBRID)
            c.par, c.s, c.hout = _ptr(ctl.par), _ptr(ctl.sum), _ptr(ctl.out)
            c.has_parts = 1
        else:
            c = self._new(DNN)
            c.rate = np.inf if ctl.move_bound.limit is None else float(ctl.move_bound.limit)
        self._network(c, ctl)
        return c

    def _guard(self, ctl) -> _Ctl | None:
        g = ctl.guard
        inner = self._learned(ctl.inner) if _kind(ctl.inner) in ("dnn", "hybrid") else None
        if inner is None or g._c is None:
            return None
        c = self._new(GUARD)
        c.inner = ctypes.pointer(inner)
        if ctl.fallback is not None:
            fb = self._nmpc(ctl.fallback)
            if fb is None:
                return None
            c.fallback = ctypes.pointer(fb)
        c.guard_kind, c.gpar, c.glimit = g._args[0], _ptr(g._par), float(g.limit)
        c.fired, c.firing = ctl.fired, int(ctl._firing)
        c.has_parts = inner.has_parts
        self.guard = (c, ctl)
        return c

    def _labels(self, ctl) -> _Ctl | None:
        inner = self.node(ctl.learner)
        expert = self._nmpc(ctl.expert)
        if inner is None or expert is None:
            return None
        c = self._new(LABELS)
        c.inner, c.expert = ctypes.pointer(inner), ctypes.pointer(expert)
        c.labels = _ptr(ctl.labels)
        self.labellers.append(ctl)
        c.has_parts = inner.has_parts
        return c


class NativeRun:
    """A prepared run (:func:`prepare`)."""

    def __init__(self, state, root: _Ctl, builder: _Builder):
        self.state, self.root, self.builder = state, root, builder
        case, rec = state.case, state.rec
        L = _Loop()
        L.n, L.nc = case.n_steps, case.plant_calls
        ref = np.ascontiguousarray(state.ref)
        L.nref, L.ref, L.h = ref.shape[2], _ptr(ref), case.control_step
        L.lo[:], L.hi[:] = np.tile(case.lower, 2).tolist(), np.tile(case.upper, 2).tolist()
        L.lever[:], L.consts[:] = list(map(float, case.lever_arm)), state.consts.tolist()
        # the loop's own copies: T_int and T_intd at the step about to run
        self.tint, self.tintd = np.array(state.tint, float), np.array(state.tintd, float)
        self.tintd_true = np.array(state.tintd_true if state.tintd_true is not None
                                   else np.zeros(3), float)
        L.tint, L.tintd, L.tintd_true = _ptr(self.tint), _ptr(self.tintd), _ptr(self.tintd_true)
        L.plant = _fn(state.plant)
        keep = [ref]
        w = state.world
        if w is not None:
            L.world = 1
            L.sense = _fn(w.sense_fn)
            if w.noise is not None:
                # the C loop reads one row of the sensor's noise input per step
                if w.noise.shape != (case.n_steps, w.sense_fn.arg["noise"].size):
                    raise RuntimeError(f"sensor noise of shape {w.noise.shape} for "
                                       f"{case.n_steps} steps")
                keep.append(np.ascontiguousarray(w.noise, float))
                L.noise = _ptr(keep[-1])
            act = w.actuator
            L.delay = len(act.queue)
            queue = np.zeros(3 * max(L.delay, 1))
            keep.append(queue)
            L.queue = _ptr(queue)
            lim = w.w.torque_limit
            L.has_limit = int(lim is not None)
            if lim is not None:
                L.tlim[:] = np.broadcast_to(np.asarray(lim, float), 3).tolist()
            free = act.free if act.free is not None else np.zeros(3, bool)
            L.free_joint[:] = [int(f) for f in free]
            L.applied = _ptr(act.applied)
        r = _Rec()
        for name in _REC_FIELDS:
            if name in rec:
                setattr(r, name, _ptr(rec[name]))
        r.status, r.iterations = _ptr(rec["solver_status"]), _ptr(rec["solver_iterations"])
        r.solve_time, r.step_time = _ptr(rec["solver_time"]), _ptr(rec["step_time"])
        self.loop, self.rec, self.keep = L, r, keep
        fn = state.kernels.lib.exo_loop_run
        fn.argtypes = [POINTER(_Loop), POINTER(_Ctl), POINTER(_Rec)]
        fn.restype = c_int
        self._fn = fn

    def run(self) -> int:
        """Run the loop; returns the steps it ran (see :func:`exo.simulator.simulate`)."""
        k = int(self._fn(ctypes.byref(self.loop), ctypes.byref(self.root), ctypes.byref(self.rec)))
        h = self.state.case.control_step
        for c, ctl in self.builder.nmpcs:  # what the Python controllers keep besides buffers
            if ctl.solver._est is not None:
                ctl.solver._est.recorded = bool(c.recorded)
            if c.last_k >= 0:  # the time of its last step, as its Python step records it
                ctl._t_last = float(c.last_k) * h
        for ctl in self.builder.labellers:
            ctl._k = k
        for buf, am in self.builder.models:
            am.applied = buf[9:12].copy()
            am.line = deque((buf[12 + 3 * i:15 + 3 * i].copy() for i in range(am.delay + 1)),
                            maxlen=am.delay + 1)
        guard = self.builder.guard
        if guard is not None:
            c, ctl = guard
            ctl.fired, ctl._firing = int(c.fired), bool(c.firing)
        return k


def prepare(state) -> NativeRun | None:
    """The compiled run of ``state`` (:class:`exo.simulator.LoopState`), or None when its
    controller (or a part of it) has no C twin (module doc)."""
    if getattr(state.kernels.lib, "exo_loop_run", None) is None:
        return None
    builder = _Builder(state.kernels.lib)
    root = builder.node(state.controller)
    if root is None:
        return None
    return NativeRun(state, root, builder)


def has_native(ctl) -> bool:
    """Whether ``ctl`` has a twin in the compiled loop (else it runs in the Python loop)."""
    return _kind(ctl) is not None
