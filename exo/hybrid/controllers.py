"""Every controller behind the simulator's controller interface (:class:`exo.sim.protocol.Controller`).

* :class:`NmpcController` — the NMPC expert.
* :class:`DnnController` — NMPC-DNN: the network alone, ``T_R(k) = O(k)``.
* :class:`PiOnBase` — the baselines NMPC + PI and PI alone (the same law as the hybrid's).
* :class:`HybridController` — Hybrid NMPC-DNN-PI (Eq. 10)::

      T_R(k) = O(k) + K_P e(k) + K_I Σ_{i=1..k} e(i),   e = F_int − F_intd  (N)

  a sum over control steps, as written.  Optional (off by default, which reproduces Eq. 10
  exactly): anti-windup, which clamps ``|K_I Σ e|`` to ``integral_limit`` and stops adding
  to the sum while the output is saturated in the direction the error pushes, output
  saturation ``|T_R| ≤ output_limit``, and the move bound ``|T_R(k) − T_R(k−1)| ≤
  rate_limit`` (:class:`RateLimit`, also on NMPC-DNN and the PI baselines: the NMPC's own
  ``|Δu| ≤ du_max``, which a static network cannot learn).

The network (scalers folded in) and the PI law run in hand-written C (``csrc/policy.c``)
behind one ctypes call per step: the hybrid's network and PI together, the PI baselines'
PI alone (``exo_pi_step``, the same function).  Without a compiler, or with
``compiled=False``, the same laws run as interpreted CasADi functions (:func:`pi_law`,
:func:`hybrid_function`, :func:`pi_function`), which the tests also use as the reference
of the C code.

Every controller has the members of :class:`exo.sim.protocol.Controller` (``name``,
``kernels``, ``last_solve``, ``last_parts``, ``reset``, ``step``, ``set_applied``,
``run_meta``); the wrappers (:class:`PiOnBase`, :class:`ExpertLabels`,
:class:`GuardedController`) use only those of what they wrap.
"""

from __future__ import annotations

from collections import deque

import casadi as ca
import numpy as np

from exo.config import registry
from exo.config.registry import BuildInputs
from exo.config.schema import ExoConfig, Guard, Hybrid
from exo.core.errors import ExoError
from exo.model.world import ActuatorModel
from exo.native.cbuild import find_compiler
from exo.native.compiled_loop import Builder, ptr
from exo.native.layout import HYBRID_OUT, OBS, PI_PAR
from exo.net.network import input_width, observation_index
from exo.net.policy import CPiLaw, CPolicy, NumpyPolicy, policy_expression, policy_function
from exo.nmpc.kernels import InterpretedCall, Kernels, kernels_for
from exo.nmpc.observer import check_detectable
from exo.nmpc.problem import NmpcProblem
from exo.nmpc.result import SolveResult
from exo.nmpc.solver import GaussNewtonSolver
from exo.sim.protocol import Controller, Observation
from exo.sim.simulator import SimCase

_TR_PREV = OBS.slice("tr_prev")


def pi_law(O, e, s, par):
    """Eq. 10's PI on top of a base torque ``O``: ``T = O + K_P e + K_I Σe`` with the
    optional anti-windup and saturation (module doc); returns ``(T, P, I, s⁺)``.  The
    reference of policy.c's ``exo_pi_step``, which does the same operations in the same
    order (so the two agree bit for bit)."""
    kp, ki = par[PI_PAR.offset("kp")], par[PI_PAR.offset("ki")]
    ilim, ulim = par[PI_PAR.offset("integral_limit")], par[PI_PAR.offset("output_limit")]
    aw = par[PI_PAR.offset("anti_windup")]
    s_try = s + e
    unsat = O + kp * e + ki * s_try
    # conditional integration: hold the sum when the output saturates and e pushes further
    pushing = ca.logic_and(aw > 0, ca.logic_and(ca.fabs(unsat) > ulim, e * unsat > 0))
    s_new = ca.if_else(pushing, s, s_try)
    # clamp |K_I s| ≤ I_lim (ki = 0: nothing to clamp)
    bound = ca.if_else(ki > 0, ilim / ca.fmax(ki, 1e-300), ca.inf)
    s_new = ca.fmin(ca.fmax(s_new, -bound), bound)
    P, I = kp * e, ki * s_new
    T = ca.fmin(ca.fmax(O + P + I, -ulim), ulim)
    return T, P, I, s_new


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


def pi_function() -> ca.Function:
    """``pi(O, tint, tintd, s, par) -> (T_R, P, I, s⁺)``: the same law on any base torque
    ``O`` (the NMPC's for NMPC + PI, zero for PI alone)."""
    O, tint, tintd = ca.SX.sym("O", 3), ca.SX.sym("tint", 3), ca.SX.sym("tintd", 3)
    s, par = ca.SX.sym("s", 3), ca.SX.sym("par", PI_PAR.total)
    T, P, I, s_new = pi_law(O, (tint - tintd) / PI_PAR.view(par, "lever"), s, par)
    return ca.Function("exo_pi", [O, tint, tintd, s, par], [T, P, I, s_new],
                       ["O", "tint", "tintd", "s", "par"], ["T_R", "P", "I", "s_next"])


def step_ki(gains: Hybrid, control_step: float | None) -> float:
    """K_I per control step: ``ki · h / reference_step`` (``ki`` itself at the reference
    step, without one, or when the step is not known yet), so the integral gains the same
    per second at every step."""
    ref = gains.reference_step
    if control_step is None or ref is None or control_step == ref:
        return gains.ki
    return gains.ki * control_step / ref


def pi_parameters(gains: Hybrid, lever_arm, control_step: float | None = None) -> np.ndarray:
    """``par`` of :data:`PI_PAR` from the config's ``hybrid`` section, at ``control_step``
    (:func:`step_ki`)."""
    par = PI_PAR.zeros()
    v = PI_PAR.views(par)
    v["kp"][:], v["ki"][:] = gains.kp, step_ki(gains, control_step)
    v["integral_limit"][:] = gains.integral_limit if gains.anti_windup else np.inf
    v["output_limit"][:] = gains.output_limit if gains.output_limit is not None else np.inf
    v["anti_windup"][:], v["lever"][:] = float(gains.anti_windup), lever_arm
    v["rate_limit"][:] = gains.rate_limit if gains.rate_limit is not None else np.inf
    return par


class NmpcController:
    """The NMPC expert behind the controller interface."""

    name = "nmpc"
    last_parts = None  # no split of T_R
    learns_applied = True  # step(obs, applied=): what the robot got, when not its own output

    def __init__(self, cfg: ExoConfig, kernels: Kernels | None = None):
        self.cfg = cfg
        self.kernels = kernels or kernels_for(cfg)
        self.solver: GaussNewtonSolver | None = None
        self.last_solve: SolveResult | None = None
        self._t_last: float | None = None  # when the last solve ran (the observer's step)
        self.actuator: ActuatorModel | None = None

    def reset(self, case: SimCase) -> None:
        """Ready for a run of ``case``; a new problem (another robot or step) gets its own
        solver, and an observer whose disturbance is not detectable for it is refused in one
        line before the run's first step."""
        problem = NmpcProblem.from_config(self.cfg, case.robot, case.control_step)
        if self.solver is None or self.solver.problem != problem:
            obs = self.cfg.nmpc.disturbance_observer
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


class RateLimit:
    """``|T_R(k) − T_R(k−1)| ≤ limit`` per joint (``hybrid.rate_limit``; None: off)."""

    def __init__(self, limit: float | None):
        self.limit = limit
        self.prev = np.zeros(3)

    def reset(self) -> None:
        self.prev[:] = 0.0

    def __call__(self, u: np.ndarray) -> np.ndarray:
        if self.limit is not None:
            u = self.prev + np.clip(u - self.prev, -self.limit, self.limit)
        self.prev[:] = u
        return u


class PiOnBase:
    """Eq. 10's PI added to a base controller's output (``base=None``: PI alone, T_R =
    K_P e + K_I Σe).  With NMPC as the base this is the NMPC + PI baseline: the same PI as
    the hybrid, on the expert instead of its imitation.  The base sees its *own* previous
    output as the previously applied torque, so that its move bound and cost are those of
    the expert alone; with zero gains the output is the base's, bit for bit.
    ``last_parts = (O, P, I)`` as for the hybrid.

    The PI runs in C (:class:`~exo.net.policy.CPiLaw`) when a compiler is there and
    ``compiled``, else as the interpreted CasADi :func:`pi_function`; both give the same
    numbers bit for bit.  The move bound stays :class:`RateLimit`'s ``prev + clip(T −
    prev)`` in either case: the C step's clamp (``prev + rate`` when ``T`` exceeds it)
    rounds differently, and the closed loop amplifies a last-bit change into N·m (4.5 N·m
    on NMPC + PI's T_R in one measured run), so the baselines would no longer give the
    runs they were evaluated with."""

    def __init__(self, base: Controller | None, gains: Hybrid, lever_arm,
                 name: str | None = None, compiled: bool = True):
        self.base = base
        self.name = name or (f"{base.name}+pi" if base is not None else "pi")
        self.kernels = base.kernels if base is not None else None
        par = pi_parameters(gains, lever_arm)
        self.gains = gains
        self.compiled = compiled and find_compiler() is not None
        if self.compiled:
            self._c = CPiLaw(par)
            self._sum, self._O = self._c.s, self._c.O
        else:
            self._call = InterpretedCall(pi_function())
            self._call.arg["par"][:] = par
            self._sum, self._O = self._call.arg["s"], self._call.arg["O"]
        self.last_parts = (np.zeros(3), np.zeros(3), np.zeros(3))
        self.last_solve: SolveResult | None = None
        self.move_bound = RateLimit(gains.rate_limit)

    def reset(self, case: SimCase) -> None:
        par = self._c.par if self.compiled else self._call.arg["par"]
        PI_PAR.view(par, "ki")[:] = step_ki(self.gains, getattr(case, "control_step", None))
        self._sum[:] = 0.0
        self._O[:] = 0.0
        self.move_bound.reset()
        if self.base is not None:
            self.base.reset(case)
        self.last_solve = None

    def step(self, obs: Observation) -> np.ndarray:
        if self.base is not None:
            own = Observation(obs.t, obs.vector.copy(), obs.fint, obs.fintd)
            own.vector[_TR_PREV] = self._O  # the base's own previous output
            if getattr(self.base, "learns_applied", False):  # its estimate learns from the real one
                self._O[:] = self.base.step(own, applied=obs.tr_prev)
            else:
                self._O[:] = self.base.step(own)
            self.last_solve = self.base.last_solve
        if self.compiled:
            c = self._c
            c.tint[:], c.tintd[:] = obs.tint, obs.tintd
            c()
            T, P, I = c.views["T_R"], c.views["P"], c.views["I"]
        else:
            c = self._call
            c.arg["tint"][:], c.arg["tintd"][:] = obs.tint, obs.tintd
            c()
            self._sum[:] = c.res["s_next"]
            T, P, I = c.res["T_R"], c.res["P"], c.res["I"]
        self.last_parts = (self._O.copy(), P.copy(), I.copy())
        return self.move_bound(T.copy())

    def set_applied(self, u: np.ndarray) -> None:
        """The move bound continues from ``u``; the base still sees its own last output."""
        self.move_bound.prev[:] = u

    def native_node(self, b: Builder):
        """Its node in the compiled loop: the PI law's buffers, on the NMPC's node or on
        nothing (None: the PI interpreted, or a base without a twin)."""
        if not self.compiled:
            return None
        c = b.new("pi")
        if self.base is not None:
            base = b.node(self.base) if getattr(self.base, "learns_applied", False) else None
            if base is None:
                return None
            c.base = b.link(base)
        law = self._c
        c.par, c.s, c.O, c.hout = (ptr(x) for x in (law.par, law.s, law.O, law.out))
        c.prev = ptr(self.move_bound.prev)
        c.has_rate = int(self.move_bound.limit is not None)
        c.rate = float(self.move_bound.limit or 0.0)
        c.has_parts = 1
        return c

    def run_meta(self) -> dict:
        return {}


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



def build_nmpc(inp: BuildInputs) -> NmpcController:
    return NmpcController(inp.cfg, inp.kernels)


def build_nmpc_pi(inp: BuildInputs) -> PiOnBase:
    return PiOnBase(NmpcController(inp.cfg, inp.kernels), inp.cfg.hybrid,
                    tuple(inp.cfg.straps.lever_arm))


def build_pi(inp: BuildInputs) -> PiOnBase:
    return PiOnBase(None, inp.cfg.hybrid, tuple(inp.cfg.straps.lever_arm))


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
    fallback = NmpcController(cfg, inp.kernels) if cfg.guard.fallback == "nmpc" else None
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


def make_controller(name: str, cfg: ExoConfig, kernels: Kernels | None,
                    policy: NumpyPolicy | None = None, input_set: str | None = None) -> Controller:
    """A fresh controller by name (any registered one, :mod:`exo.config.registry`); the learned
    ones need ``policy`` and its ``input_set``."""
    return registry.spec(name).builder()(BuildInputs(cfg, kernels, policy, input_set))
