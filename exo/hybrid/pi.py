"""The PI law of Eq. 10 and the baselines built on it: NMPC + PI and PI alone
(:class:`PiOnBase`, the same law as the hybrid's).

Optional (off by default, which reproduces Eq. 10 exactly): anti-windup, which clamps
``|K_I Σ e|`` to ``integral_limit`` and stops adding to the sum while the output is
saturated in the direction the error pushes, output saturation ``|T_R| ≤ output_limit``,
and the move bound ``|T_R(k) − T_R(k−1)| ≤ rate_limit`` (:class:`RateLimit`, also on
NMPC-DNN: the NMPC's own ``|Δu| ≤ du_max``, which a static network cannot learn).

The law runs in hand-written C (``exo_pi_step`` in ``csrc/policy.c``, the function the
hybrid's step calls too); without a compiler, or with ``compiled=False``, as the
interpreted CasADi :func:`pi_function` (built on :func:`pi_law`), which the tests use as the
C code's reference."""

from __future__ import annotations

import casadi as ca
import numpy as np

from exo.config.registry import BuildInputs
from exo.config.schema import Hybrid
from exo.hybrid.expert import NmpcController
from exo.native.cbuild import find_compiler
from exo.native.compiled_loop import Builder, ptr
from exo.native.layout import OBS, PI_PAR
from exo.net.policy import CPiLaw
from exo.nmpc.kernels import InterpretedCall
from exo.nmpc.result import SolveResult
from exo.sim.case import SimCase
from exo.sim.protocol import Controller, Observation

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


def build_nmpc_pi(inp: BuildInputs) -> PiOnBase:
    return PiOnBase(NmpcController.from_config(inp.cfg, inp.kernels), inp.cfg.hybrid,
                    tuple(inp.cfg.straps.lever_arm))


def build_pi(inp: BuildInputs) -> PiOnBase:
    return PiOnBase(None, inp.cfg.hybrid, tuple(inp.cfg.straps.lever_arm))
