"""The learned controllers behind the simulator's controller interface.

* :class:`DnnController` — NMPC-DNN: the network alone, ``T_R(k) = O(k)``.
* :class:`HybridController` — Hybrid NMPC-DNN-PI (Eq. 10)::

      T_R(k) = O(k) + K_P e(k) + K_I Σ_{i=1..k} e(i),   e = F_int − F_intd  (N)

  a sum over control steps, as written.  Optional (off by default, which reproduces Eq. 10
  exactly): anti-windup, which clamps ``|K_I Σ e|`` to ``integral_limit`` and stops adding
  to the sum while the output is saturated in the direction the error pushes, and output
  saturation ``|T_R| ≤ output_limit``.

Both evaluate the network (scalers folded in) and, for the hybrid, the PI law as one CasADi
function: generated C behind one ctypes call per step, or interpreted CasADi without a
compiler (``compiled=False``).
"""

from __future__ import annotations

import ctypes

import casadi as ca
import numpy as np

from exo.config import Hybrid
from exo.kernels import CompiledCall, InterpretedCall, compile_functions, find_compiler
from exo.network import NumpyPolicy, policy_expression, policy_function


def hybrid_function(policy: NumpyPolicy) -> ca.Function:
    """``hybrid(x, s, par) -> (T_R, O, P, I, s⁺)`` with ``par = (K_P, K_I, I_lim, U_lim,
    anti_windup, r₁, r₂, r₃)`` (limits may be ``inf``; anti_windup 0 or 1), ``s`` the
    running sum of ``e`` before this step and ``e = (T_int − T_intd) / r`` taken from the
    network inputs ``x``."""
    n_in = policy.layers[0][0].shape[1]
    x, s, par = ca.SX.sym("x", n_in), ca.SX.sym("s", 3), ca.SX.sym("par", 8)
    kp, ki, ilim, ulim, aw = par[0], par[1], par[2], par[3], par[4]
    e = (x[6:9] - x[9:12]) / par[5:8]
    O = policy_expression(policy.layers, x)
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
    return ca.Function("exo_hybrid", [x, s, par], [T, O, P, I, s_new],
                       ["x", "s", "par"], ["T_R", "O", "P", "I", "s_next"])


def _make_call(fn: ca.Function, compiled: bool):
    """Generated C when asked for and a compiler exists; else CasADi, interpreted."""
    if compiled and find_compiler() is not None:
        return CompiledCall(fn, ctypes.CDLL(str(compile_functions([fn], "policies"))))
    return InterpretedCall(fn)


class _LearnedController:
    def __init__(self, fn: ca.Function, input_set: str, compiled: bool):
        self.with_prev = input_set == "paper+prev"
        self.call = _make_call(fn, compiled)
        self.compiled = isinstance(self.call, CompiledCall)

    def _fill(self, obs) -> None:
        x = self.call.inputs[0]
        x[0:3] = obs.theta
        x[3:6] = obs.dtheta
        x[6:9] = obs.tint
        x[9:12] = obs.tintd
        if self.with_prev:
            x[12:15] = obs.tr_prev


class DnnController(_LearnedController):
    """NMPC-DNN: the network's output applied as is."""

    name = "nmpc-dnn"

    def __init__(self, policy: NumpyPolicy, input_set: str, compiled: bool = True):
        super().__init__(policy_function(policy), input_set, compiled)

    def reset(self, case) -> None:
        pass

    def step(self, obs) -> np.ndarray:
        self._fill(obs)
        self.call()
        return self.call.outputs[0].copy()



class HybridController(_LearnedController):
    """Hybrid NMPC-DNN-PI (Eq. 10); ``last_parts`` holds ``(O, K_P e, K_I Σe)`` of the
    last step (the split of Fig. 6).  The running sum lives in the call's buffers."""

    name = "hybrid"

    def __init__(self, policy: NumpyPolicy, input_set: str, gains: Hybrid,
                 lever_arm: tuple[float, float, float], compiled: bool = True):
        super().__init__(hybrid_function(policy), input_set, compiled)
        ilim = gains.integral_limit if gains.anti_windup else np.inf
        ulim = gains.output_limit if gains.output_limit is not None else np.inf
        self.call.inputs[2][:] = (gains.kp, gains.ki, ilim, ulim, float(gains.anti_windup),
                                  *lever_arm)
        out = self.call.outputs
        self.last_parts = (out[1], out[2], out[3])  # views, valid until the next step

    def reset(self, case) -> None:
        self.call.inputs[1][:] = 0.0

    @property
    def integral_sum(self) -> np.ndarray:
        return self.call.inputs[1].copy()

    def step(self, obs) -> np.ndarray:
        c = self.call
        self._fill(obs)
        c()
        c.inputs[1][:] = c.outputs[4]
        return c.outputs[0].copy()
