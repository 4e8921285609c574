"""The learned controllers:

* :class:`DnnController` — NMPC-DNN: the network alone, ``T_R(k) = O(k)``;
* :class:`HybridController` — Hybrid NMPC-DNN-PI (Eq. 10)::

      T_R(k) = O(k) + K_P e(k) + K_I Σ_{i=1..k} e(i),   e = F_int − F_intd  (N)

  a sum over control steps, as written, with the PI law's options (:mod:`exo.hybrid.pi`).

The network (scalers folded in) and the PI law run in hand-written C (``csrc/policy.c``)
behind one ctypes call per step; without a compiler, or with ``compiled=False``, as the
interpreted CasADi :func:`hybrid_function`, which the tests use as the C code's reference.
Either is put behind the runtime guard when ``guard.enabled``: :class:`InputGuard` tests the
input against the training envelope (``guard.kind``: the scaled box or a Mahalanobis
distance, widened by ``guard.margin``); :class:`GuardedController` hands a step outside it
to the fallback (the NMPC, or hold the last torque) and counts the steps it did."""

from __future__ import annotations

import casadi as ca
import numpy as np

from exo.config.registry import BuildInputs
from exo.config.schema import Guard, Hybrid
from exo.core.errors import ExoError
from exo.hybrid.expert import NmpcController
from exo.hybrid.pi import RateLimit, pi_law, pi_parameters, step_ki
from exo.native.cbuild import find_compiler
from exo.native.compiled_loop import Builder, ptr
from exo.native.layout import HYBRID_OUT, OBS, PI_PAR
from exo.net.network import input_width, observation_index
from exo.net.policy import CPolicy, NumpyPolicy, policy_expression, policy_function
from exo.nmpc.kernels import InterpretedCall, Kernels
from exo.nmpc.result import SolveResult
from exo.sim.case import SimCase
from exo.sim.protocol import Controller, Observation


def hybrid_function(policy: NumpyPolicy) -> ca.Function:
    """``hybrid(x, s, par) -> (T_R, O, P, I, s⁺)`` with ``par`` laid out as :data:`PI_PAR`
    (anti_windup 0 or 1), ``s`` the running sum of ``e`` before this step and
    ``e = (T_int − T_intd) / r`` taken from the network inputs ``x``."""
    n_in = policy.layers[0][0].shape[1]
    x, s, par = ca.SX.sym("x", n_in), ca.SX.sym("s", 3), ca.SX.sym("par", PI_PAR.total)
    e = (OBS.view(x, "tint") - OBS.view(x, "tintd")) / PI_PAR.view(par, "lever")
    O = policy_expression(policy.layers, x)
    T, P, I, s_new = pi_law(O, e, s, par)
    return ca.Function("exo_hybrid", [x, s, par], [T, O, P, I, s_new],
                       ["x", "s", "par"], ["T_R", "O", "P", "I", "s_next"])


class _LearnedController:
    """Shared input handling: ``x`` = the input set's fields of :attr:`Observation.vector`
    (a slice of its first entries for the paper's sets)."""

    move_bound: RateLimit
    """``|T_R(k) − T_R(k−1)|`` bound; set by each subclass."""

    def __init__(self, policy: NumpyPolicy, input_set: str, compiled: bool):
        self.compiled = compiled and find_compiler() is not None
        self.cpolicy = CPolicy(policy) if self.compiled else None

        self.n_in = input_width(input_set)
        self.index = observation_index(input_set)
        """Where the network's inputs sit in :attr:`Observation.vector`."""
        self.kernels: Kernels | None = None  # no NMPC
        self.last_solve: SolveResult | None = None

    envelope: InputGuard | None = None
    """The config's guard test, for reporting how much of a run left the training
    envelope (set by the build, whether the guard is on or not)."""

    def set_applied(self, u: np.ndarray) -> None:
        """The move bound continues from ``u`` (the network and the integral are
        unaffected)."""
        self.move_bound.prev[:] = u

    def outside_envelope_pct(self, obs: np.ndarray) -> float | None:
        """The share of a run's steps whose network input (rows of the observations
        ``obs``) is outside the training envelope by the guard's test, %; None without a
        test."""
        if self.envelope is None:
            return None
        return float(100 * np.mean(self.envelope.outside_rows(obs[:, self.index])))

    def _network(self, c, b: Builder) -> None:
        """The network's fields of a node: its layers, inputs, output and move bound."""
        cp = self.cpolicy
        c.sizes, c.n_layers, c.params = ptr(cp.sizes), cp.n_layers, ptr(cp.params)
        c.y, c.work = ptr(cp.y), ptr(cp.work)
        index = np.arange(self.n_in)[self.index] if isinstance(self.index, slice) else self.index
        index = np.ascontiguousarray(index, np.int64)
        x = np.zeros(len(index))
        b.keep += [index, x]
        c.index, c.n_in, c.x = ptr(index), len(index), ptr(x)
        c.prev = ptr(self.move_bound.prev)

    def run_meta(self) -> dict:
        return {}


class DnnController(_LearnedController):
    """NMPC-DNN: the network's output applied as is."""

    name = "nmpc-dnn"
    last_parts = None

    def __init__(self, policy: NumpyPolicy, input_set: str, compiled: bool = True,
                 rate_limit: float | None = None):
        super().__init__(policy, input_set, compiled)
        self.move_bound = RateLimit(rate_limit)
        if self.cpolicy is not None:
            self._x, self._y = self.cpolicy.x, self.cpolicy.y
            lim = np.inf if rate_limit is None else float(rate_limit)
            self._run = lambda: self.cpolicy.limited(lim, self.move_bound.prev.ctypes.data)
        else:
            call = InterpretedCall(policy_function(policy))
            self._run, self._x, self._y = call, call.inputs[0], call.outputs[0]

    def reset(self, case: SimCase) -> None:
        self.move_bound.reset()

    def native_node(self, b: Builder):
        """Its node in the compiled loop (None: the network interpreted)."""
        if self.cpolicy is None:
            return None
        c = b.new("dnn")
        c.rate = np.inf if self.move_bound.limit is None else float(self.move_bound.limit)
        self._network(c, b)
        return c

    def step(self, obs: Observation) -> np.ndarray:
        self._x[:] = obs.vector[self.index]
        self._run()
        if self.cpolicy is not None:
            return self._y.copy()  # the move bound was applied in C
        return self.move_bound(self._y.copy())


class HybridController(_LearnedController):
    """Hybrid NMPC-DNN-PI (Eq. 10); ``last_parts`` holds ``(O, K_P e, K_I Σe)`` of the
    last step (views, valid until the next step): the split of Fig. 6."""

    name = "hybrid"

    def __init__(self, policy: NumpyPolicy, input_set: str, gains: Hybrid,
                 lever_arm: tuple[float, float, float], compiled: bool = True):
        super().__init__(policy, input_set, compiled)
        self.par = pi_parameters(gains, lever_arm)
        self.gains = gains
        self.sum = np.zeros(3)
        self.out = HYBRID_OUT.zeros()
        parts = HYBRID_OUT.views(self.out)
        self._T = parts["T_R"]
        self.last_parts = (parts["O"], parts["P"], parts["I"])
        self.move_bound = RateLimit(gains.rate_limit)
        if self.cpolicy is not None:
            self._x = self.cpolicy.x
            self._ptrs = (self.par.ctypes.data, self.sum.ctypes.data, self.move_bound.prev.ctypes.data,
                          self.out.ctypes.data)
        else:
            self._call = InterpretedCall(hybrid_function(policy))
            self._x = self._call.inputs[0]
            self._call.arg["par"][:] = self.par

    def reset(self, case: SimCase) -> None:
        PI_PAR.view(self.par, "ki")[:] = step_ki(self.gains, getattr(case, "control_step", None))
        if self.cpolicy is None:
            self._call.arg["par"][:] = self.par
        self.sum[:] = 0.0
        self.move_bound.reset()

    @property
    def integral_sum(self) -> np.ndarray:
        return self.sum.copy()

    def native_node(self, b: Builder):
        """Its node in the compiled loop: the PI's parameters, sum and output, the network
        (None: interpreted)."""
        if self.cpolicy is None:
            return None
        c = b.new("hybrid")
        c.par, c.s, c.hout = ptr(self.par), ptr(self.sum), ptr(self.out)
        c.has_parts = 1
        self._network(c, b)
        return c

    def step(self, obs: Observation) -> np.ndarray:
        self._x[:] = obs.vector[self.index]
        if self.cpolicy is not None:
            self.cpolicy.hybrid_step(*self._ptrs)  # the move bound included, in C
            return self._T.copy()
        else:
            c = self._call
            c.arg["s"][:] = self.sum
            c()
            for name in ("T_R", "O", "P", "I"):
                HYBRID_OUT.view(self.out, name)[:] = c.res[name]
            self.sum[:] = c.res["s_next"]
        return self.move_bound(self._T.copy())


class InputGuard:
    """Is a network input inside the training envelope (``guard`` config)?  'range': every
    input within the training min/max widened by ``margin`` × its range (a constant
    column, e.g. one control step, by 1e-6 of its value: float32 storage); 'mahalanobis':
    ``|W (x_s − mean)|² ≤ threshold`` with the mean and whitening ``W`` saved at training
    time.  A non-finite input is always outside.  The min/max are the model's training
    inputs' (``input_envelope``), which after DAgger exceed its warm-started scalers."""

    def __init__(self, guard: Guard, policy: NumpyPolicy, cpolicy: CPolicy | None = None):
        self.kind = guard.kind
        sx = policy.input_scaler
        self.a, self.b = sx.a, sx.b
        env = policy.envelope or {}
        if guard.kind == "range":
            lo = np.asarray(env.get("lo", sx.lo), float)
            hi = np.asarray(env.get("hi", sx.hi), float)
            tol = guard.margin * (hi - lo) + 1e-6 * np.maximum(np.abs(lo), np.abs(hi)) + 1e-12
            self.lo, self.hi = lo - tol, hi + tol
            self.limit = 0.0
            par = [self.lo, self.hi]
        else:
            if not env:
                raise ExoError("guard.kind mahalanobis: the model has no input_envelope (trained "
                               "before the guard existed); retrain, or use guard.kind range")
            self.mean, self.W = np.asarray(env["mean"]), np.asarray(env["whiten"])
            self.limit = guard.threshold if guard.threshold is not None else 2.0 * env["d2_max"]
            par = [self.a, self.b, self.mean, self.W.ravel()]
        # the same test in C (policy.c's exo_guard) when the network runs there
        self._c = cpolicy.guard if cpolicy is not None else None
        self._par = np.ascontiguousarray(np.concatenate(par), float)
        self._x = np.zeros(len(self.a))
        self._args = (0 if guard.kind == "range" else 1, len(self.a), self._x.ctypes.data,
                      self._par.ctypes.data, float(self.limit))

    def native(self) -> tuple[int, np.ndarray] | None:
        """The test as the compiled loop runs it, ``(kind, parameters)`` (0 range, 1
        Mahalanobis; policy.c's ``exo_guard``), or None when the network runs interpreted."""
        return None if self._c is None else (self._args[0], self._par)

    def outside_rows(self, X: np.ndarray) -> np.ndarray:
        """:meth:`outside` for each row of ``X`` (numpy's arithmetic; the C test may differ
        on a row within rounding of the envelope's edge)."""
        X = np.asarray(X, float)
        if self.kind == "range":
            return ~np.all((X >= self.lo) & (X <= self.hi), axis=1)
        Z = (self.a * X + self.b - self.mean) @ self.W.T
        return ~(np.einsum("ij,ij->i", Z, Z) <= self.limit)

    def outside(self, x: np.ndarray) -> bool:
        if self._c is not None:
            self._x[:] = x
            return bool(self._c(*self._args))
        if self.kind == "range":
            return not bool(np.all((x >= self.lo) & (x <= self.hi)))
        z = self.W @ (self.a * x + self.b - self.mean)
        return not bool(z @ z <= self.limit)


class GuardedController:
    """A learned controller behind an :class:`InputGuard`: while the input is outside, the
    fallback (the NMPC, or ``None``: the previous output held) gives ``T_R`` and the
    learner is not stepped (its integral holds; its move bound restarts from the applied
    torque).  The NMPC fallback starts cold each time the guard starts firing (its warm
    start would date from its last use).  :attr:`fired` counts the steps it fired in the
    last run."""

    def __init__(self, inner: DnnController | HybridController, guard: InputGuard,
                 fallback: NmpcController | None):
        self.inner, self.guard, self.fallback = inner, guard, fallback
        self.name = inner.name
        self.kernels = fallback.kernels if fallback is not None else None
        self.index = inner.index
        self.fired = 0
        self._firing = False
        self.last_solve: SolveResult | None = None
        self._held = (np.zeros(3), np.zeros(3), np.zeros(3))
        self.last_parts = inner.last_parts

    def reset(self, case: SimCase) -> None:
        self.inner.reset(case)
        if self.fallback is not None:
            self.fallback.reset(case)
        self.fired = 0
        self._firing = False
        self.last_parts = self.inner.last_parts

    def step(self, obs: Observation) -> np.ndarray:
        if not self.guard.outside(obs.vector[self.index]):
            self._firing = False
            self.last_solve = None
            self.last_parts = self.inner.last_parts
            return self.inner.step(obs)
        self.fired += 1
        if self.fallback is not None:
            if not self._firing:
                self.fallback.cold_start()
            u = self.fallback.step(obs)
            self.last_solve = self.fallback.last_solve
        else:
            u = obs.tr_prev.copy()
            self.last_solve = None
        self._firing = True
        self.inner.set_applied(u)  # the learner's move bound starts from what was applied
        if self.inner.last_parts is not None:
            self._held[0][:] = u
            self.last_parts = self._held
        return u

    def set_applied(self, u: np.ndarray) -> None:
        self.inner.set_applied(u)

    def run_meta(self) -> dict:
        return {"guard_fires": self.fired}

    def outside_envelope_pct(self, obs: np.ndarray) -> float | None:
        return self.inner.outside_envelope_pct(obs)

    def native_node(self, b: Builder):
        """Its node in the compiled loop: the learner's, the test's, the NMPC fallback's
        (None: a part of them without a twin)."""
        learned = isinstance(self.inner, DnnController | HybridController)
        inner = b.node(self.inner) if learned else None
        test = self.guard.native()
        if inner is None or test is None:
            return None
        c = b.new("guard")
        c.inner = b.link(inner)
        if self.fallback is not None:
            fb = b.node(self.fallback)
            if fb is None:
                return None
            c.fallback = b.link(fb)
        c.guard_kind, c.gpar, c.glimit = test[0], ptr(test[1]), float(self.guard.limit)
        c.fired, c.firing = self.fired, int(self._firing)
        c.has_parts = inner.has_parts

        def sync(steps: int, h: float) -> None:
            self.fired, self._firing = int(c.fired), bool(c.firing)

        b.after(sync)
        return c


def _learned(inp: BuildInputs, name: str) -> NumpyPolicy:
    if inp.policy is None:
        raise ValueError(f"controller {name!r} needs a trained policy")
    return inp.policy


def _guarded(inp: BuildInputs, ctl: DnnController | HybridController) -> Controller:
    """``ctl`` behind the runtime guard when ``guard.enabled``; either way with the guard's
    test for the envelope report (none for a model saved without the envelope a
    Mahalanobis test needs)."""
    cfg = inp.cfg
    try:
        ctl.envelope = InputGuard(cfg.guard, inp.policy)
    except ExoError:
        ctl.envelope = None
    if not cfg.guard.enabled:
        return ctl
    fallback = NmpcController.from_config(cfg, inp.kernels) if cfg.guard.fallback == "nmpc" else None
    return GuardedController(ctl, InputGuard(cfg.guard, inp.policy, ctl.cpolicy), fallback)


def build_dnn(inp: BuildInputs) -> Controller:
    policy = _learned(inp, "nmpc-dnn")
    ctl = DnnController(policy, inp.input_set or policy.input_set,
                        rate_limit=inp.cfg.hybrid.rate_limit)
    return _guarded(inp, ctl)


def build_hybrid(inp: BuildInputs) -> Controller:
    policy = _learned(inp, "hybrid")
    ctl = HybridController(policy, inp.input_set or policy.input_set, inp.cfg.hybrid,
                           tuple(inp.cfg.straps.lever_arm))
    return _guarded(inp, ctl)
