"""An interaction-aware NMPC (``coupled``): the robot, the straps, the person's motion and
the actuator in one prediction, and the interaction torque's error as its cost.

The paper's expert (SPEC §5) predicts the robot alone with ``T_int`` held at its measured
value and tracks the admittance target of Eqs. 8–9; the force loop closes through the
straps and the person, outside its model, over a horizon (3 steps, 6 ms) shorter than the
actuator it drives (docs/world.md).  This controller predicts the torque it causes:

* **robot** (Eq. 1, nominal parameters) under the applied torque, the predicted strap
  torque and a disturbance estimate ``d̂`` (the offset-free NMPC's, on this model);
* **straps** (SPEC §4, nominal stiffness and damping): ``T_int = K_s (θ_h − θ_R) + B_s
  (θ̇_h − θ̇_R)`` at every RK4 stage;
* **person** as a motion source, ``θ_h(t) = θ̂_h + θ̇̂_h t + ½ θ̈̂_h t²`` over the horizon: the
  person's brain (SPEC §4) tracks its own reference and cancels the interaction torque it
  feels (after a 2 ms sensing lag), so the person's motion does not answer the robot's
  torque within a horizon; the state comes from an observer (below);
* **actuator** at its nominal values (``world.actuation``): the commands already in the
  delay line and the first-order lag as a state (step ``j`` applies the lag's mean over
  the step, as ``nmpc.actuator_model: lag+delay``).

The cost over the steps the moves can reach (those after the delay) is

    J = Σ_j ‖w_f ∘ (T_int,j − T_intd(θ_R,j))‖² + r_m Σ_i ‖Δu_i‖²,   T_intd = −G_e(θ_R)

(the paper's desired torque at the *predicted* robot angles, with the controllers' nominal
person), ``|Δu| ≤ nmpc.du_max`` per step on the command, ``coupled.moves`` moves then held.
The horizon is set in seconds (``coupled.horizon``) and becomes ``round(horizon / h)``
steps at each control step ``h``.  It is solved by the same Gauss–Newton SQP as the paper's
expert, on a generated residual and Jacobian (:mod:`exo.control.coupled_prediction`).  The
whole step is C where a compiler is there (``csrc/coupled.c``, called by both loops); the
Python step here is its reference and runs where there is none.

**Observers.** The robot measures its angles and the cuff torque; the strap's deflection
tells the person's state: ``y = T_int + K_s θ_R + B_s θ̇_R = K_s θ_h + B_s θ̇_h`` per joint.
Where the sensor's velocity is the state's (the ideal world), a steady-state Kalman filter
of ``(θ_h, θ̇_h, θ̈_h)`` driven by white jerk (``coupled.human_jerk``) reads the person from
``y`` (:class:`HumanObserver`), and ``d̂`` learns from the model's one-step error as the
offset-free NMPC's does.  Where the velocity is a difference of a quantised encoder angle
(``world.sensing.velocity: difference``), that difference, through the straps' damping, is
N·m of noise on the predicted T_int, so the robot, its disturbance and the person are
estimated together from the encoder angle and the cuff torque alone, by an extended
Kalman filter on the model's own step (:mod:`exo.control.coupled_observers`).  The person
is observable exactly when ``K_s > 0`` (the observability matrix of the triple integrator with output
``(K_s, B_s, 0)`` is triangular with ``K_s`` on its diagonal), so a config without straps is
refused before any run.
"""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from exo.config.registry import BuildInputs, ControllerSpec, register
from exo.config.section import PosFloat, Strict
from exo.control.coupled_observers import HumanObserver, JointObserver
from exo.control.coupled_prediction import compiled_calls

PosVec3 = tuple[PosFloat, PosFloat, PosFloat]


class CoupledSection(Strict):
    """The interaction-aware NMPC (``coupled``); its move bound is ``nmpc.du_max`` and its
    disturbance estimate ``nmpc.disturbance_observer``'s settings."""

    horizon: Annotated[float, Field(gt=0, le=0.5)] = 0.03
    """Prediction horizon, s (``round(horizon / h)`` steps at a control step ``h``; it must
    reach past the loop delay).  In the ideal world 40 ms made the tall bodies' fast squats
    ring at 6–9 Hz (3.6 % of the ankle's T_R power above 5 Hz, 60 ms: 8.9 % on one of them),
    30 ms keeps every population cell under 2 %; in the realistic world 30 ms holds 162 of
    the population's 168 cells against 157 (docs/results.md)."""
    moves: Annotated[int, Field(ge=1, le=10)] = 3
    """Input moves over the horizon (the first ``moves`` steps after the delay; the command
    is held after them)."""
    force_weight: PosVec3 = (1.0, 1.0, 1.0)
    """w_f: weight on T_int − T_intd per predicted step, 1/(N·m)."""
    move_weight: Annotated[float, Field(ge=0)] = 0.01
    """r_m: weight on each move's square, 1/(N·m)²."""
    human_jerk: PosFloat = 2000.0
    """Spectral density of the person's jerk in the human observer's model, rad²/s⁵ (larger:
    a faster, noisier estimate)."""
    torque_noise: PosFloat = 0.5
    """σ of the strap-deflection measurement ``y`` the human observer assumes, N·m."""
    velocity: Literal["auto", "sensor", "observer"] = "auto"
    """The robot's velocity the prediction starts from: the sensor's, or the robot
    observer's (its own one-step model corrected by the encoder angle; module doc);
    ``auto``: the observer when the world's velocity is an encoder difference
    (``world.sensing.velocity``), the sensor's otherwise."""
    robot_accel: PosFloat = 0.001
    """Spectral density of the robot's unmodelled acceleration in the joint observer
    (:class:`JointObserver`), rad²/s³ (larger: trusts the encoder more than the model).
    Small, so that what the model does not explain goes to the disturbance estimate
    (which holds the robot's model error, friction and d(t) alike) rather than to white
    noise: at 1.0 the estimate lagged the paper's 15 N·m sinusoid by ~0.5 s at the ankle
    and the expert held 96 of the realistic population's 168 cells, at 0.001 it holds 157
    (docs/results.md, "What makes the interaction-aware expert miss")."""
    disturbance_drift: PosFloat = 100.0
    """Spectral density of the disturbance's drift in the joint observer, (N·m)²/s
    (larger: a faster disturbance estimate)."""
    substeps: Annotated[int, Field(ge=1, le=20)] = 2
    """Integration steps per control step in the prediction
    (:func:`exo.control.coupled_prediction.imex_step`)."""
    max_iter: Annotated[int, Field(ge=1, le=200)] = 10
    """Gauss–Newton iterations per control step (reaching it is flagged per solve)."""
    tol: PosFloat = 1e-4
    """The iteration stops when the largest move changes by less, N·m.  The second
    Gauss–Newton step is already this small: 1e-8 instead costs a third residual and
    Jacobian per step and moves T_R by < 1e-8 N·m (docs/controllers.md)."""


MAX_STEPS = 200
"""The longest horizon in control steps (the generated prediction grows with it)."""


def horizon_steps(section: CoupledSection, control_step: float) -> int:
    return max(1, round(section.horizon / control_step))


def config_problem(cfg, control_steps) -> str | None:
    """Why ``cfg`` cannot run the coupled NMPC at any of ``control_steps`` (one line), or
    None: a horizon that does not reach past the loop delay, one beyond
    :data:`MAX_STEPS`, straps without stiffness (the human observer is blind)."""
    sec = cfg.coupled
    stiff = np.asarray(cfg.straps.stiffness, float)
    if np.any(stiff <= 0):
        return ("coupled: straps.stiffness must be > 0 on every joint: the human observer reads "
                "the person from the straps' deflection")
    delay = 0 if cfg.world is None else cfg.world.actuation.delay_steps
    for h in sorted(set(control_steps)):
        P = horizon_steps(sec, h)
        if P > MAX_STEPS:
            return (f"coupled.horizon: {sec.horizon} s is {P} steps at {h * 1e3:g} ms, beyond "
                    f"{MAX_STEPS}")
        if P < delay + sec.moves:
            return (f"coupled.horizon: {sec.horizon} s is {P} steps at {h * 1e3:g} ms, shorter "
                    f"than the loop delay ({delay}) plus coupled.moves ({sec.moves})")
    return None


# -- the controller ---------------------------------------------------------------------

class CoupledController:
    """The interaction-aware NMPC behind the controller interface (module doc)."""

    name = "coupled"
    kernels = None  # no loop kernels of its own (its library is its own: compiled_calls)
    last_parts = None
    learns_applied = True  # NMPC + PI hands it the torque the robot really got
    use_c = True
    """Step by ``csrc/coupled.c`` where it is compiled (False: the Python reference, which
    the tests compare it with)."""

    def __init__(self, section: CoupledSection, du_max: float, observer, world):
        self.section = section
        self.du_max = du_max
        self.observer_cfg = observer  # nmpc.disturbance_observer (None: no d̂)
        self.world = world  # the config's world section (None: the ideal world)
        self.last_solve = None
        self._key = None

    def reset(self, case) -> None:
        from exo.model.world import ActuatorModel, lag_coefficients, nominal_value

        sec, h = self.section, case.control_step
        w = self.world
        d = 0 if w is None else w.actuation.delay_steps
        P = horizon_steps(sec, h)
        if P < d + sec.moves or P > MAX_STEPS:
            raise ValueError(f"coupled: {P} steps at {h} s against a delay of {d} and "
                             f"{sec.moves} moves")
        self.M, self.P, self.d, self.h = sec.moves, P, d, h
        lag = np.zeros(6)
        self.actuator = None
        if w is not None:
            e, beta = lag_coefficients(nominal_value(w.actuation.lag), h)
            lag = np.concatenate([e, beta])
            lim = w.actuation.torque_limit
            self.actuator = ActuatorModel(e, beta, d, None if lim is None else np.asarray(lim))
        rj, step, self._qp, self._cstep = compiled_calls(self.M, self.P, self.d, sec.substeps)
        self._rj, self._step = rj, step
        # the calls are shared by every controller of this structure in the process: what
        # they hold is written again before each use (_use)
        self._consts = {"pr": case.robot.vector(), "ph": case.model_human.vector(),
                        "strap": np.asarray(case.strap, float), "lag": lag,
                        "h": np.array([h]), "wf": np.asarray(sec.force_weight, float),
                        "rm": np.array([np.sqrt(sec.move_weight)])}
        self._use()
        self.human = HumanObserver(case.strap, h, sec.human_jerk, sec.torque_noise)
        self.dhat = np.zeros(3)
        ob = self.observer_cfg
        if ob is not None:
            from exo.nmpc.observer import masks, step_gain

            self._gain = step_gain(ob, h)
            self._wout, self._jmask = masks(ob)
            self._limit = np.inf if ob.limit is None else ob.limit
        self.joint = None  # the joint observer; None: the sensor's state, d̂ as the NMPC's
        sensing = None if w is None else w.sensing
        by = sec.velocity
        if by == "auto":
            by = "observer" if sensing is not None and sensing.velocity == "difference" else "sensor"
        if by == "observer":
            bits = None if sensing is None else sensing.encoder_bits
            noise = 0.0 if sensing is None else float(np.max(nominal_value(sensing.torque_noise)))
            self.joint = JointObserver(case.strap, h, sec.robot_accel, sec.disturbance_drift,
                                       sec.human_jerk,
                                       0.0 if bits is None else 2 * np.pi / 2**bits,
                                       max(noise, sec.torque_noise))
        if ob is not None and self.joint is None:
            self._check_detectable(ob)
        self._prev = None  # (x, hum) at the last step, for the disturbance estimate
        self._t_last = None
        self.z = np.zeros(3 * self.M)
        self.last_solve = None
        self._cbuf = None  # the C step's buffer (None: the step in Python)
        if self._cstep is not None and self.use_c:
            self._fill_buffer(case, lag)

    def _use(self) -> None:
        """Write this controller's constants into the shared generated calls."""
        a, s, c = self._rj.arg, self._step.arg, self._consts
        for name, v in c.items():
            a[name][:] = v
        s["pr"][:], s["strap"][:], s["h"][:] = c["pr"], c["strap"], c["h"]

    def load_problem(self) -> None:
        """Put the last solve's problem (its start, person, pending means, lagged torque,
        previous T_R and disturbance estimate, and the constants) into the residual's call,
        ``_rj``, whichever step (C or Python) solved it."""
        self._use()
        if self._cbuf is not None:  # the C step keeps it in its buffer
            v, a = self._cv, self._rj.arg
            for name in ("x0", "hum", "ta", "uprev", "pre"):
                a[name][:] = v[name]
            a["dh"][:] = v["dhat"]

    def _check_detectable(self, ob) -> None:
        """Refuse (one line) a disturbance estimate whose observed outputs do not determine
        the estimated joints (:func:`exo.nmpc.observer.detectability_problem`), judged on this
        model's input map at standing (its rank does not depend on the posture)."""
        from exo.core.errors import ExoError
        from exo.nmpc.observer import detectability_problem

        standing = np.array([np.pi / 2, 0.0, 0.0])
        self._prev = (np.concatenate([standing, np.zeros(3)]),
                      np.concatenate([standing, np.zeros(6)]))
        _, G = self._model(np.zeros(3))
        if (why := detectability_problem(ob, G)) is not None:
            raise ExoError(why)

    def _fill_buffer(self, case, lag) -> None:
        """The C step's buffer (:func:`exo.native.layout.coupled_layout`): every constant this
        reset set, the state as after it.  Its state lives there from now on."""
        from exo.native.layout import CPL_OUT, OBS, coupled_layout

        sec = self.section
        lay = coupled_layout(self.M, self.d)
        buf, out = lay.zeros(), CPL_OUT.zeros()
        v = lay.views(buf)
        v["h"][:], v["du_max"][:], v["tol"][:] = self.h, self.du_max, sec.tol
        v["max_iter"][:] = sec.max_iter
        v["joint"][:], v["est"][:] = self.joint is not None, self.observer_cfg is not None
        v["limit"][:] = np.inf
        if self.observer_cfg is not None:
            v["gain"][:], v["wout"][:], v["jmask"][:] = self._gain, self._wout, self._jmask
            v["limit"][:] = self._limit
        v["pr"][:], v["ph"][:] = case.robot.vector(), case.model_human.vector()
        v["strap"][:], v["lag"][:] = case.strap, lag
        v["wf"][:], v["rm"][:] = sec.force_weight, np.sqrt(sec.move_weight)
        am = self.actuator
        if am is not None:
            v["am"][:], v["am_e"][:], v["am_beta"][:] = 1.0, am.e, am.beta
            if am.limit is not None:
                v["am_has_limit"][:], v["am_limit"][:] = 1.0, np.broadcast_to(am.limit, 3)
        if self.joint is not None:
            jo = self.joint
            v["Q"][:], v["R"][:], v["Fh"][:] = jo.Q.ravel(), np.diag(jo.R), jo.Fh.ravel()
        for i, (F, Hm, L) in enumerate(self.human.filters):
            v["hF"][9 * i:9 * i + 9], v["hH"][3 * i:3 * i + 3] = F.ravel(), Hm
            v["hL"][3 * i:3 * i + 3] = L
        self._cbuf, self._cout, self._cv = buf, out, v
        self._out = CPL_OUT.views(out)
        self._own_obs = np.zeros(OBS.total)
        self.z = v["z"]  # the moves live in the buffer

    def _model(self, applied) -> tuple[np.ndarray, np.ndarray]:
        """The last step predicted by the model (from the state and person recorded then,
        under the mean torque ``applied`` over it and ``d̂``): ``(x̂⁻, G = ∂x̂⁻/∂d̂)``."""
        s = self._step
        s.arg["x0"][:], s.arg["hum"][:] = self._prev
        s.arg["applied"][:], s.arg["dh"][:] = applied, self.dhat
        s()
        return s.res["xpred"].copy(), s.res["G"].reshape(3, 6).T.copy()

    def _model_full(self, applied) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_model` with ``∂x̂⁻/∂(x, d, hum)`` (6 × 18)."""
        xpred, _ = self._model(applied)
        return xpred, self._step.res["F"].reshape(18, 6).T.copy()

    def _estimate(self, x, xpred, G) -> None:
        """``d̂`` from the one-step prediction error ``x − x̂⁻`` (the offset-free NMPC's
        update, :mod:`exo.nmpc.observer`, on this model)."""
        if self.observer_cfg is None:
            return
        Gs = (self._wout[:, None] * G) * self._jmask[None, :]
        A = Gs.T @ Gs + np.diag(1.0 - self._jmask)
        delta = np.linalg.solve(A, Gs.T @ (self._wout * (x - xpred)))
        self.dhat = np.clip(self.dhat + self._gain * delta, -self._limit, self._limit)

    def step(self, obs, applied: np.ndarray | None = None) -> np.ndarray:
        if self._cbuf is not None:
            return self._step_c(obs, applied)
        return self._step_python(obs, applied)

    def _step_c(self, obs, applied) -> np.ndarray:
        """The step by ``csrc/coupled.c`` (the one the compiled loop calls)."""
        from exo.nmpc.result import SolveResult

        vec = self._own_obs
        vec[:] = obs.vector
        app = None if applied is None else np.ascontiguousarray(applied, float)
        self._cstep(self._cbuf, obs.t, vec, app, self._cout)
        r = self._out
        u = r["u"].copy()
        self.last_solve = SolveResult(u=u, status=int(r["status"][0]),
                                      iterations=int(r["iterations"][0]),
                                      solve_time=float(r["solve_time"][0]),
                                      cost=float(r["cost"][0]), z=self.z.copy())
        return u

    def native_node(self, b):
        """Its node in the compiled loop: the C step's address and buffer (None: the step
        runs in Python)."""
        from exo.native.compiled_loop import ptr

        if self._cbuf is None:
            return None
        c = b.new("coupled")
        c.cstep, c.cbuf, c.nout, c.h = self._cstep.address, ptr(self._cbuf), ptr(self._cout), self.h
        return c

    def _step_python(self, obs, applied) -> np.ndarray:
        """The step in Python: the reference of ``csrc/coupled.c``, and the step where no
        compiler is there."""
        import time

        from exo.nmpc.result import SolveResult
        from exo.nmpc.solver import gauss_newton

        self._use()  # another controller of this structure may have written the calls
        h = self.h
        follows = self._t_last is not None and abs(obs.t - self._t_last - h) < 1e-6 * h
        self._t_last = obs.t
        sent = obs.tr_prev if applied is None else applied
        am = self.actuator
        if am is None:
            got, means, ta = sent, [], sent
        else:
            if follows:
                got = am.advance(sent)
            else:
                am.reset(sent)
                got = sent
            means, ta = am.through_delay()
        x = obs.vector[0:6].copy()
        if self.joint is not None:  # the robot and the person, estimated together
            jo = self.joint
            if follows and self._prev is not None and jo.started:
                xpred, F = self._model_full(got)
                est = jo.update(xpred, F, x[0:3], obs.tint)
                lim = self._limit if self.observer_cfg is not None else np.inf
                est[6:9] = np.clip(est[6:9], -lim, lim)
            else:
                jo.start(x[0:3], x[3:6], obs.tint, self.human.strap)
                est = jo.s
            x, self.dhat, hum = est[0:6].copy(), est[6:9].copy(), est[9:18].copy()
        else:
            if follows and self._prev is not None:
                xpred, G = self._model(got)
                self._estimate(x, xpred, G)
            hum = self.human.update(x[0:3], x[3:6], obs.tint)
        self._prev = (x, hum)
        a = self._rj.arg
        a["x0"][:], a["hum"][:], a["uprev"][:], a["dh"][:] = x, hum, obs.tr_prev, self.dhat
        a["ta"][:] = ta
        if means:
            a["pre"][:] = np.concatenate(means)
        z = self.z
        z[:-3] = z[3:].copy()  # the last solution, one step on
        z[-3:] = 0.0
        t0 = time.perf_counter()
        z, iters, cost, status = gauss_newton(self._eval, z, self.du_max, self.section.tol,
                                              self.section.max_iter, qp=self._qp)
        self.z = z
        u = obs.tr_prev + z[0:3]
        self.last_solve = SolveResult(u=u, status=status, iterations=iters,
                                      solve_time=time.perf_counter() - t0, cost=cost, z=z.copy())
        return u

    def _eval(self, z):
        rj = self._rj
        rj.arg["z"][:] = z
        rj()
        return rj.res["r"].copy(), rj.res["J"].reshape(-1, z.size, order="F").copy()

    def predicted_error(self, z: np.ndarray | None = None) -> np.ndarray:
        """``T_int − T_intd`` the last solve predicted at the end of each step after the
        delay (``P − d`` rows; ``z``: other moves), from the residual's rows."""
        rj = self._rj
        self.load_problem()
        rj.arg["z"][:] = self.z if z is None else z
        rj()
        rows = rj.res["r"][:3 * (self.P - self.d)].reshape(-1, 3)

        return rows / np.asarray(self.section.force_weight)

    def last_estimate(self) -> np.ndarray:
        """The robot's state and the person's ``(θ_h, θ̇_h, θ̈_h)`` the last step's
        prediction started from (15 values)."""
        if self._cbuf is not None:
            return np.concatenate([self._cv["x0"], self._cv["hum"]])
        return np.concatenate(self._prev)

    def last_disturbance(self) -> np.ndarray:
        """The disturbance estimate ``d̂`` the last step's prediction held (3 values, N·m;
        with the opposite sign to the plant's d(t))."""
        if self._cbuf is not None:
            return self._cv["dhat"].copy()
        return self.dhat.copy()

    def set_applied(self, u: np.ndarray) -> None:
        """Nothing to do: the next observation carries the command sent."""

    def run_meta(self) -> dict:
        return {"horizon_steps": self.P}


def build(inp: BuildInputs) -> CoupledController:
    cfg = inp.cfg
    return CoupledController(inp.section("coupled"), cfg.nmpc.du_max,
                             cfg.nmpc.disturbance_observer, cfg.world)


def build_pi(inp: BuildInputs):
    from exo.hybrid.pi import PiOnBase

    cfg = inp.cfg
    return PiOnBase(build(inp), cfg.hybrid, tuple(cfg.straps.lever_arm))


register(ControllerSpec(
    "coupled", "Coupled NMPC", build, section="coupled", section_model=CoupledSection,
    order=80, check=config_problem,
    summary="an NMPC of the robot, straps, person's motion and actuator on T_int - T_intd"))
register(ControllerSpec(
    "coupled+pi", "Coupled NMPC + PI", build_pi, order=90, reads=("coupled",),
    check=config_problem,
    summary="Eq. 10's PI on the coupled NMPC's output"))
