"""Closed-loop simulation of human + exoskeleton + straps (SPEC §4, §6).

A controller is anything with the members of :class:`Controller`: ``reset(case)``,
``step(obs) -> T_R`` (N·m, 3) and the diagnostics a run records (``last_solve``, a
:class:`~exo.nmpc.result.SolveResult`; ``last_parts``; ``run_meta()``).  The plant advances one
control step per call of the compiled ``plant_step`` (RK4 substeps, zero-order hold on
``T_R``); the human's brain runs at every substep.

A run records, per control step ``k`` at ``t_k = k h``: the state at ``t_k``, the
interaction torques measured there, the torque ``T_R(k)`` the controller applied over
``[t_k, t_k + h)``, the human torque and the disturbance at ``t_k``, and the solver's
status, iterations and time.  A run stops early, marked diverged with its reason, when a
state turns non-finite or leaves the joint limits.
"""

from __future__ import annotations

import ctypes
import time
from dataclasses import dataclass, field

import numpy as np

from exo.model.chain import JOINTS
from exo.model.dynamics import ref_points
from exo.model.world import Actuator, Sensors
from exo.motion.trajectories import SquatTrajectory, path_table
from exo.native import compiled_loop
from exo.nmpc.kernels import Kernels, load_kernels
from exo.sim.case import SimCase
from exo.sim.protocol import Controller, Observation


@dataclass
class RunResult:
    """Time series of one run (arrays over control steps) and its outcome."""

    series: dict[str, np.ndarray]
    outcome: str = "ok"  # "ok" or "diverged"
    reason: str = ""
    wall_time: float = 0.0
    controller: str = "none"
    meta: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return len(self.series["t"])


def _reference_table(case: SimCase, kernels: Kernels | None = None) -> np.ndarray:
    """``(θ_ref, θ̇_ref, θ̈_ref)`` at every RK4 stage time of every plant call, shape
    (N, calls, 9 · (2 · substeps + 1)): the start, midpoint and end of each substep.

    With compiled kernels and a squat reference, the loop's library fills it
    (``exo_reference_table``, the same operations as this numpy code, which is its
    reference: equal to the last bit, tested)."""
    n, nc, ns = case.n_steps, case.plant_calls, case.substeps
    npts = ref_points(ns)
    call = case.control_step / nc
    traj = case.trajectory
    if kernels is not None and kernels.mode == "compiled" and type(traj) is SquatTrajectory:
        table = path_table(traj.shape)
        out = np.empty((n, nc, 9 * npts))
        fn = kernels.lib.exo_reference_table
        if fn.argtypes is None:  # set once per library
            fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                           ctypes.c_double, ctypes.c_void_p, ctypes.c_int, ctypes.c_void_p,
                           ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        bounds = np.array(traj.phase_bounds(), float)
        fn(n * nc, npts, call, case.substep / 2, traj.cycle_time, bounds.ctypes.data, table.n,
           table.p.ctypes.data, table.m.ctypes.data, table.a.ctypes.data, out.ctypes.data)
        return out
    starts = np.arange(n * nc) * call
    t = (starts[:, None] + np.arange(npts)[None, :] * (case.substep / 2)).ravel()
    th, thd, thdd = traj.evaluate(t)
    return np.concatenate([th, thd, thdd], axis=1).reshape(n, nc, 9 * npts)


def load_case_constants(kernels: Kernels, case: SimCase, disturbance: bool = True) -> None:
    """Fill the plant-step and observe buffers that stay fixed over a run of ``case``:
    bodies, straps, brain, sensing lag, disturbance (zeros when ``disturbance`` is false)
    and the plant call's length."""
    a = kernels.plant_step.arg
    a["h"][:] = case.control_step / case.plant_calls
    a["ph"][:], a["pr"][:] = case.human.vector(), case.robot.vector()
    a["strap"][:], a["brain"][:], a["tau_s"][:] = case.strap, case.brain, case.sensing_delay
    a["dist"][:] = case.dist if disturbance else 0.0
    ob = kernels.observe.arg
    ob["ph"][:], ob["strap"][:] = case.human.vector(), case.strap


def _divergence(theta: np.ndarray, case: SimCase, who: str, t: float) -> str:
    if not np.all(np.isfinite(theta)):
        return f"{who} state not finite at t={t:.3f} s"
    for j in range(3):
        if theta[j] < case.lower[j] or theta[j] > case.upper[j]:
            return (f"{who} {JOINTS[j]} angle {np.degrees(theta[j]):.1f}° outside "
                    f"[{np.degrees(case.lower[j]):.0f}°, {np.degrees(case.upper[j]):.0f}°] "
                    f"at t={t:.3f} s")
    return ""


_SERIES = ("theta_h", "dtheta_h", "theta_r", "dtheta_r", "T_int", "T_intd", "F_int", "F_intd",
           "T_R", "T_H", "d", "theta_ref")
"""The per-step (n, 3) series of a controlled run (``O``, ``P``, ``I`` added for a
controller that splits its output)."""


_WORLD_SERIES = ("theta_r_s", "dtheta_r_s", "T_int_s", "T_applied", "T_intd_true")
"""The series a run in a world adds (:func:`simulate`)."""


def _recorder(n: int, with_parts: bool, in_world: bool = False) -> dict[str, np.ndarray]:
    """Empty series of a run of ``n`` steps: the (n, 3) ones, NaN until written, and the
    solver's status (−1: no solve), iterations and times."""
    names = (*_SERIES, *(("O", "P", "I") if with_parts else ()), *(_WORLD_SERIES if in_world else ()))
    rec = {k: np.full((n, 3), np.nan) for k in names}
    rec.update(solver_status=np.full(n, -1, np.int8), solver_iterations=np.zeros(n, np.int16),
               solver_time=np.full(n, np.nan), step_time=np.full(n, np.nan))
    return rec


def _start(case: SimCase, kernels: Kernels, ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Put the plant at t = 0 — the human on its reference, the robot aligned with it up to
    the case's offset, the felt torque settled — and return the first (T_int, T_intd)."""
    a = kernels.plant_step.arg
    a["xh"][:] = ref[0, 0, 0:6]
    a["xr"][:] = a["xh"]
    a["xr"][0:3] += case.robot_offset
    load_case_constants(kernels, case)
    ob = kernels.observe
    ob.arg["xh"][:], ob.arg["xr"][:] = a["xh"], a["xr"]
    ob()
    tint, tintd = ob.res["T_int"].copy(), ob.res["T_intd"].copy()
    a["tfelt"][:] = tint  # the human has felt the straps' initial torque for long
    return tint, tintd


class _WorldLoop:
    """The world's side of one run (:mod:`exo.model.world`): the true plant's kernel and
    constants, the sensors (compiled: ``world_sense``, the twin of
    :class:`~exo.model.world.Sensors`) and the actuator, and the nominal human the controllers'
    T_intd comes from.  The ideal world (``case.world`` None) has none of it."""

    def __init__(self, case: SimCase, kernels: Kernels):
        w = case.world
        self.w = w
        self.step_fn = kernels.world_step
        a = self.step_fn.arg
        a["h"][:] = case.control_step / case.plant_calls
        a["ph"][:], a["pr"][:], a["strap"][:] = w.human.vector(), w.robot.vector(), w.strap
        a["brain"][:], a["tau_s"][:], a["dist"][:] = case.brain, case.sensing_delay, case.dist
        a["fric"][:] = w.friction
        ref = Sensors(w, case.control_step)  # the Python sensors: their constants and noise
        self.quantize = ref.quantize
        self.sense_fn = kernels.world_sense
        sa = self.sense_fn.arg
        sa["quantum"][:] = ref.quantum or 0.0
        sa["a_vel"][:], sa["difference"][:] = ref.a_vel, float(w.velocity == "difference")
        # a calibrated sensor reads each cuff in the ankle's units (its gains correct the
        # lever arms); T_intd is the calibrated person's when there is one
        gain = 1.0 if case.sensor_gain is None else case.sensor_gain
        sa["a_torque"][:], sa["bias"][:] = ref.a_torque, w.torque_bias
        sa["lever"][:] = w.lever_factor * gain
        sa["h"][:], sa["ph"][:] = case.control_step, case.model_human.vector()
        self.noise = ref.noise(case.n_steps)
        if self.noise is None:  # the buffer is shared by every run of this process
            sa["noise"][:] = 0.0
        self.actuator = Actuator(w, applied=a["ta0"])  # the kernel's own buffer holds it
        a["rate"][:] = self.actuator.rate
        self.observe = kernels.observe

    def start(self, xh, xr) -> tuple[np.ndarray, np.ndarray]:
        """The true T_int and the true person's T_intd at t = 0 (straps as worn), with the
        sensors at rest there and the actuator at zero."""
        ob = self.observe
        ob.arg["xh"][:], ob.arg["xr"][:] = xh, xr
        ob.arg["ph"][:], ob.arg["strap"][:] = self.w.human.vector(), self.w.strap
        ob()
        tint, tintd = ob.res["T_int"].copy(), ob.res["T_intd"].copy()
        st = self.sense_fn.arg["state"]
        st[0:3], st[3:6], st[6:9] = self.quantize(xr[0:3]), 0.0, tint / self.w.lever_factor
        self.actuator.reset()
        return tint, tintd

    def sense(self, k: int, xr, tint) -> tuple[np.ndarray, np.ndarray]:
        """What the controller reads at step ``k``: the sensed ``(θ_R, θ̇_R, T_int)`` (9)
        and the T_intd of the nominal human at the sensed angles."""
        fn = self.sense_fn
        a = fn.arg
        a["xr"][:], a["tint"][:] = xr, tint
        if self.noise is not None:
            a["noise"][:] = self.noise[k]
        fn()
        a["state"][:] = fn.res["state_next"]
        return fn.res["sensed"], fn.res["tintd"]


ENGINES = ("auto", "compiled", "python")
"""How :func:`simulate` runs the loop: ``compiled`` (one C call per run, ``csrc/loop.c``),
``python`` (the reference, step by step here) or ``auto`` (compiled when the kernels are
compiled and the controller has a C twin, else Python)."""


@dataclass
class LoopState:
    """One run, set up (the plant at t = 0, the world, the controller reset, the series
    allocated) for either engine: what the loop reads and writes."""

    case: SimCase
    kernels: Kernels
    controller: Controller
    ref: np.ndarray  # _reference_table
    plant: object  # the plant call in use: plant_step, or world_step in a world
    world: _WorldLoop | None
    tint: np.ndarray  # T_int and T_intd at the step about to run
    tintd: np.ndarray
    tintd_true: np.ndarray | None  # the true person's T_intd (a world's)
    rec: dict[str, np.ndarray]
    has_parts: bool
    consts: np.ndarray  # the observation's (mass, height, control step)


def setup_run(case: SimCase, controller: Controller, kernels: Kernels,
              compiled_reference: bool = True) -> LoopState:
    """Put the plant at t = 0 and reset ``controller`` for a run of ``case``
    (``compiled_reference``: the reference table from the loop's library when it can)."""
    ref = _reference_table(case, kernels if compiled_reference else None)
    ps = kernels.plant_step
    tint, tintd = _start(case, kernels, ref)
    world = None if case.world is None else _WorldLoop(case, kernels)
    tintd_true = None
    if world is not None:  # the true plant: its own kernel, from the same initial state
        a = ps.arg
        ws = world.step_fn
        ws.arg["xh"][:], ws.arg["xr"][:] = a["xh"], a["xr"]
        tint, tintd_true = world.start(ws.arg["xh"], ws.arg["xr"])
        ws.arg["tfelt"][:] = tint
        ps = ws
    controller.reset(case)
    has_parts = controller.last_parts is not None  # PI controllers: base, P, I
    rec = _recorder(case.n_steps, has_parts, world is not None)
    return LoopState(case, kernels, controller, ref, ps, world, tint, tintd, tintd_true, rec,
                     has_parts, np.array([*case.body, case.control_step]))


def simulate(case: SimCase, controller: Controller | None, kernels: Kernels | None = None,
             engine: str = "auto") -> RunResult:
    """Run one case; ``controller=None`` simulates the human alone (no robot, no straps).

    In a world (``case.world``), the controller reads the sensors and its own human
    model's T_intd, its commands reach the joints through the actuator, and the run
    records besides the true series the sensed ones (``theta_r_s``, ``dtheta_r_s``,
    ``T_int_s``), the torque on the joints at each step's start (``T_applied``) and the
    true person's T_intd (``T_intd_true``); ``T_intd`` is then the controller's target.

    ``engine`` (:data:`ENGINES`): the compiled loop and the Python one give the same
    series bit for bit (the tests hold them to it); only the timings differ.
    """
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)} (got {engine!r})")
    # the plant does not depend on the NMPC's horizons: any bundle with these substeps will do
    kernels = (kernels or (controller.kernels if controller is not None else None)
               or load_kernels(case.substeps, 3, 3))
    if kernels.substeps != case.substeps:
        raise ValueError("kernels were built for another number of substeps")
    if controller is None:
        return _simulate_human_alone(case, kernels)
    # the Python engine is the reference throughout: its reference table is numpy's too
    state = setup_run(case, controller, kernels, compiled_reference=engine != "python")
    wall0 = time.perf_counter()
    native = None
    if engine != "python" and kernels.mode == "compiled":
        native = compiled_loop.prepare(state)
    if native is None and engine == "compiled":
        raise ValueError(f"no compiled loop for controller {controller.name!r} "
                         f"(kernels {kernels.mode}); use engine='python'")
    k = native.run() if native is not None else _python_steps(state)
    wall = time.perf_counter() - wall0
    outcome, reason = "ok", ""
    if k < case.n_steps:
        a = state.plant.arg
        t = k * case.control_step
        reason = (_divergence(a["xh"][0:3], case, "human", t)
                  or _divergence(a["xr"][0:3], case, "robot", t))
        outcome = "diverged"
    series = {key: val[:k] for key, val in state.rec.items()}
    series["t"] = np.arange(case.n_steps)[:k] * case.control_step
    meta = controller.run_meta()
    envelope = getattr(controller, "outside_envelope_pct", None)
    if envelope is not None and k > 0:  # a learned controller: how much of the run it knew
        pct = envelope(observations(series, state.consts))
        if pct is not None:
            meta = {**meta, "outside_envelope_pct": pct}
    if state.world is not None:
        gain = np.ones(3) if case.sensor_gain is None else case.sensor_gain
        meta = {**meta, "world": case.world.summary(),
                "sensor_scale": (case.world.lever_factor * gain).tolist()}
    return RunResult(series, outcome, reason, wall, controller.name, meta)


def observations(series: dict, consts: np.ndarray) -> np.ndarray:
    """The observation vectors (:data:`exo.native.layout.OBS`, one row a step) a controller saw
    over a run, rebuilt from its series: the sensed state and T_int in a world, the true
    ones otherwise, the target T_intd, the torque it sent the step before (zeros first) and
    the case's constants."""
    n = len(series["T_R"])
    world = "theta_r_s" in series
    keys = ("theta_r_s", "dtheta_r_s", "T_int_s") if world else ("theta_r", "dtheta_r", "T_int")
    prev = np.zeros((n, 3))
    prev[1:] = series["T_R"][:-1]
    return np.hstack([*(series[key] for key in keys), series["T_intd"], prev,
                      np.broadcast_to(consts, (n, len(consts)))])


def _python_steps(state: LoopState) -> int:
    """The loop in Python (the reference of ``csrc/loop.c``); returns the number of steps
    run (fewer than the case's when a state left the joint limits or turned non-finite)."""
    case, controller, rec, world, ref = (state.case, state.controller, state.rec, state.world,
                                         state.ref)
    n, h = case.n_steps, case.control_step
    t_arr = np.arange(n) * h
    ps = state.plant
    a, res = ps.arg, ps.res
    xh, xr, felt = a["xh"], a["xr"], a["tfelt"]
    tint, tintd, tintd_true = state.tint, state.tintd, state.tintd_true
    a_t0, a_ref, a_u = a["t0"], a["ref"], a["u"]
    xh_next, xr_next, felt_next = res["xh_next"], res["xr_next"], res["tfelt_next"]
    nc = case.plant_calls
    dt_call = h / nc
    tr_prev = np.zeros(3)
    lever = case.lever_arm
    consts = state.consts
    has_parts = state.has_parts
    status, iters = rec["solver_status"], rec["solver_iterations"]
    solve_time, step_time = rec["solver_time"], rec["step_time"]
    lo6, hi6 = np.tile(case.lower, 2), np.tile(case.upper, 2)
    both = np.zeros(6)
    for k in range(n):
        t = t_arr[k]
        # one vectorised test per step (NaN fails it too); the reason comes after
        both[0:3], both[3:6] = xh[0:3], xr[0:3]
        if not np.logical_and(lo6 <= both, both <= hi6).all():
            return k
        if world is None:
            vec = np.concatenate((xr, tint, tintd, tr_prev, consts))
        else:
            sensed, tintd = world.sense(k, xr, tint)
            vec = np.concatenate((sensed, tintd, tr_prev, consts))
            tintd = vec[9:12]
        obs = Observation(t, vec, vec[6:9] / lever, vec[9:12] / lever)
        c0 = time.perf_counter()
        u = controller.step(obs)
        step_time[k] = time.perf_counter() - c0
        sol = controller.last_solve
        if sol is not None:
            status[k], iters[k], solve_time[k] = sol.status, sol.iterations, sol.solve_time
        if has_parts:
            rec["O"][k], rec["P"][k], rec["I"][k] = controller.last_parts
        r = rec
        r["theta_h"][k], r["dtheta_h"][k] = xh[0:3], xh[3:6]
        r["theta_r"][k], r["dtheta_r"][k] = xr[0:3], xr[3:6]
        r["T_int"][k], r["T_intd"][k] = tint, tintd
        # the true strap force (the observation's is the sensed one in a world)
        r["F_int"][k] = obs.fint if world is None else tint / lever
        r["F_intd"][k] = obs.fintd
        r["T_R"][k] = u
        r["theta_ref"][k] = ref[k, 0, 0:3]
        if world is None:
            a_u[:] = u
        else:
            r["theta_r_s"][k], r["dtheta_r_s"][k], r["T_int_s"][k] = vec[0:3], vec[3:6], vec[6:9]
            r["T_intd_true"][k] = tintd_true
            act = world.actuator
            c = act.command(u)
            r["T_applied"][k] = act.applied
            a_u[:] = c
        for c_i in range(nc):
            a_t0[:] = t + c_i * dt_call
            a_ref[:] = ref[k, c_i]
            ps()
            if c_i == 0:
                r["T_H"][k], r["d"][k] = res["T_H"], res["d"]
            xh[:], xr[:], felt[:] = xh_next, xr_next, felt_next
            if world is not None:
                a["ta0"][:] = res["ta_next"]  # = act.applied (the same buffer)
        tint, tintd = res["T_int"].copy(), res["T_intd"].copy()
        if world is not None:
            tintd_true = tintd
        tr_prev = np.array(u, float)
    return n


def _simulate_human_alone(case: SimCase, kernels: Kernels) -> RunResult:
    n, h = case.n_steps, case.control_step
    ref = _reference_table(case, kernels)
    hs = kernels.human_step
    a, res = hs.arg, hs.res
    xh, a_t0, a_ref = a["xh"], a["t0"], a["ref"]
    xh[:] = ref[0, 0, 0:6]
    nc = case.plant_calls
    a["h"][:] = h / nc
    person = case.human if case.world is None else case.world.human  # the person as they are
    a["ph"][:], a["brain"][:] = person.vector(), case.brain
    th = np.full((n, 3), np.nan)
    dth = np.full((n, 3), np.nan)
    T_H = np.full((n, 3), np.nan)
    t_arr = np.arange(n) * h
    wall0 = time.perf_counter()
    outcome, reason, k = "ok", "", n
    for k in range(n):
        reason = _divergence(xh[0:3], case, "human", t_arr[k])
        if reason:
            outcome = "diverged"
            break
        th[k], dth[k] = xh[0:3], xh[3:6]
        for c in range(nc):
            a_t0[:] = t_arr[k] + c * h / nc
            a_ref[:] = ref[k, c]
            hs()
            if c == 0:
                T_H[k] = res["T_H"]
            xh[:] = res["xh_next"]
    else:
        k = n
    series = {"t": t_arr[:k], "theta_h": th[:k], "dtheta_h": dth[:k], "T_H": T_H[:k],
              "theta_ref": ref[:k, 0, 0:3]}
    return RunResult(series, outcome, reason, time.perf_counter() - wall0, "none")
