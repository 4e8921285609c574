"""An independent check of exo's coupled plant in MuJoCo (docs/crosscheck.md).

The plant of SPEC §1–4 — the human chain, the straps, the exoskeleton chain — is written
once more, as an MJCF model built from the case's numbers alone (:func:`exo.sim.mjcf.mjcf`), and
MuJoCo's own multibody code (its composite-rigid-body mass matrix, recursive Newton–Euler
bias forces, tendon passive forces and RK4 integrator) advances it.  Nothing of exo's
dynamics (:mod:`exo.model.chain`, :mod:`exo.model.dynamics`) goes into the MuJoCo side; exo's side is
its own plant step, so the two meet only in the numbers compared.

How exo's plant maps onto MuJoCo (x forward, exo's y up is MuJoCo's z up)::

    link i of a chain       a body at its lower joint, its x axis along the link
    θ1, θ2, θ3              hinges about −y: θ1 absolute from the horizontal, θ2, θ3
                            relative (a child body's hinge), so φ_a = θ1 + … + θa
    m_i, Lc_i, I_i          <inertial mass=m pos="Lc 0 0" diaginertia="I I I">: only the
                            component about the hinge axis enters a planar motion
    foot fixed              both shanks hinged to the world at the origin (the ankle)
    strap i                 a fixed tendon, length θ_h,i − θ_R,i, stiffness K_s,i, damping
                            B_s,i, rest length 0: its passive force −K Δθ − B Δθ̇ acts with
                            coefficient +1 on the human joint, −1 on the robot's, i.e.
                            −T_int on the human and +T_int on the robot, exactly SPEC §4
    T_R                     motor on the robot joint, held over the control step (ZOH)
    d(t)                    −d(t) on every robot joint (qfrc_applied), at every RK4 stage
    T̂_int                   a filter actuator's activation, dT̂/dt = (T_int − T̂)/τ_s with its
                            input set to T_int at every RK4 stage; its force, T̂, on the
                            human joint is the brain's feed-forward of the felt torque
    T_H − T̂_int             motor on the human joint: the brain's M_h v + C_h θ̇_h + G_h with
                            MuJoCo's M (qM) and bias (qfrc_bias) at every RK4 stage

The straps are tendons, not forces computed outside the model, because a fixed tendon's
length and velocity are exactly ``Δθ`` and ``Δθ̇`` and its spring–damper is evaluated by
MuJoCo inside every RK4 stage, so T_int is MuJoCo's and needs no callback; the brain and
the disturbance, which depend on the reference and on time, are set by MuJoCo's control
callback, which MuJoCo calls at every RK4 stage (:class:`MujocoPlant`).

Two checks (:func:`one_step_check`, :func:`closed_loop`):

* one step: from recorded states of a run, both engines integrate one control step with
  the recorded ``T_R`` (and the case's brain and disturbance), and the end states and
  T_int are compared;
* a closed loop: exo's controller reads MuJoCo's state and MuJoCo steps the plant; the
  run's figures of merit (:func:`exo.sim.metrics.run_metrics`) are compared with exo's own.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Any

import numpy as np

from exo.core.errors import ExoError
from exo.model.chain import JOINTS, Chain
from exo.sim.case import SimCase
from exo.sim.mjcf import check_case, mjcf, require_mujoco
from exo.sim.protocol import Controller, Observation
from exo.sim.simulator import RunResult, load_case_constants

# -- the model ---------------------------------------------------------------------------


# -- the plant in MuJoCo ------------------------------------------------------------------

@contextmanager
def _control_callback(mujoco, fn):
    """MuJoCo's (process-global) control callback set to ``fn`` for the block."""
    before = mujoco.get_mjcb_control()
    mujoco.set_mjcb_control(fn)
    try:
        yield
    finally:
        mujoco.set_mjcb_control(before)


def disturbance(t: float, dist: np.ndarray) -> float:
    """``d(t) = Σ a sin(ω t + φ)`` over the case's terms (SPEC §6), N·m."""
    a, w, phi = dist[0::3], dist[1::3], dist[2::3]
    return float(np.sum(a * np.sin(w * t + phi)))


def reference_table(case: SimCase, steps: np.ndarray | None = None) -> np.ndarray:
    """``(θ_ref, θ̇_ref, θ̈_ref)`` at every RK4 stage time of every plant call of the
    control steps ``steps`` (default: all), shape (len(steps), calls, 9 (2 substeps + 1)):
    the reference is the input both engines share, from the case's trajectory."""
    steps = np.arange(case.n_steps) if steps is None else np.asarray(steps)
    nc, ns = case.plant_calls, case.substeps
    npts = 2 * ns + 1
    call = case.control_step / nc
    starts = (steps[:, None] * nc + np.arange(nc)[None, :]).ravel() * call
    t = (starts[:, None] + np.arange(npts)[None, :] * (case.substep / 2)).ravel()
    th, thd, thdd = case.trajectory.evaluate(t)
    return np.concatenate([th, thd, thdd], axis=1).reshape(len(steps), nc, 9 * npts)


class MujocoPlant:
    """The case's plant compiled in MuJoCo, advanced one control step at a time.

    The state is ``(x_h, x_R, T̂_int)`` as exo's: ``x = (θ, θ̇)`` per chain (rad, rad/s)
    and the felt torque (the filter actuators' activations, N·m).  Within a step MuJoCo's
    RK4 calls :meth:`_stage` at every stage, which sets the brain's torque from MuJoCo's
    own M and bias at that stage's state and reference, the felt torque's input T_int and
    the disturbance at the stage's time.
    """

    def __init__(self, case: SimCase, with_robot: bool = True):
        mujoco = require_mujoco()
        check_case(case)
        self.mujoco = mujoco
        self.case = case
        self.with_robot = with_robot
        self.xml = mjcf(case, with_robot)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model

        def ids(kind, names):
            return np.array([mujoco.mj_name2id(m, kind, n) for n in names])

        J, A = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR
        self.h_q = m.jnt_qposadr[ids(J, [f"human_{j}" for j in JOINTS])]
        self.h_v = m.jnt_dofadr[ids(J, [f"human_{j}" for j in JOINTS])]
        self.brain = ids(A, [f"brain_{j}" for j in JOINTS])
        if with_robot:
            self.r_q = m.jnt_qposadr[ids(J, [f"robot_{j}" for j in JOINTS])]
            self.r_v = m.jnt_dofadr[ids(J, [f"robot_{j}" for j in JOINTS])]
            self.motor = ids(A, [f"robot_{j}" for j in JOINTS])
            self.felt = ids(A, [f"felt_{j}" for j in JOINTS])
            self.felt_act = m.actuator_actadr[self.felt]
            self.K = np.array(m.tendon_stiffness).ravel()[:3].copy()
            self.B = np.array(m.tendon_damping).ravel()[:3].copy()
        self.kp, self.kd = case.brain[0:3], case.brain[3:6]
        self.dist = case.dist
        self.h_call = case.control_step / case.plant_calls  # exo's plant call
        self.dt = self.h_call / case.substeps  # = model.opt.timestep
        self._mv = np.zeros(m.nv)
        self._vec = np.zeros(m.nv)
        self._ref_call = np.zeros(9 * (2 * case.substeps + 1))
        self._t_call = 0.0
        self.stages = 0  # RK4 stages evaluated (the callback's calls)
        self._scratch = mujoco.MjData(m)

    # the callback, at every RK4 stage ------------------------------------------------
    def _stage(self, m, d) -> None:
        if d is not self.data:  # a scratch evaluation: no controls to set
            return
        self.stages += 1
        j = round((d.time - self._t_call) / (self.dt / 2))
        j = min(max(j, 0), 2 * self.case.substeps)
        ref = self._ref_call[9 * j:9 * j + 9]
        self._set_brain(d, ref)
        if self.with_robot:
            d.ctrl[self.felt] = self.interaction_torque()
            d.qfrc_applied[self.r_v] = -disturbance(d.time, self.dist)

    def _set_brain(self, d, ref) -> None:
        """The brain's ``M_h v + C_h θ̇_h + G_h`` (SPEC §4) on its motors, from MuJoCo's
        ``qM`` and ``qfrc_bias`` at the current stage (the felt torque is its own actuator)."""
        q, qd = d.qpos[self.h_q], d.qvel[self.h_v]
        v = ref[6:9] + self.kd * (ref[3:6] - qd) + self.kp * (ref[0:3] - q)
        self._vec[:] = 0.0
        self._vec[self.h_v] = v
        self.mujoco.mj_mulM(self.model, d, self._mv, self._vec)
        d.ctrl[self.brain] = self._mv[self.h_v] + d.qfrc_bias[self.h_v]

    # state ---------------------------------------------------------------------------
    def set_state(self, xh, xr=None, tfelt=None, t: float = 0.0) -> None:
        d = self.data
        d.qpos[self.h_q], d.qvel[self.h_v] = xh[0:3], xh[3:6]
        if self.with_robot:
            d.qpos[self.r_q], d.qvel[self.r_v] = xr[0:3], xr[3:6]
            d.act[self.felt_act] = tfelt
        d.time = t

    def state(self) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        d = self.data
        xh = np.concatenate([d.qpos[self.h_q], d.qvel[self.h_v]])
        if not self.with_robot:
            return xh, None, None
        return (xh, np.concatenate([d.qpos[self.r_q], d.qvel[self.r_v]]),
                d.act[self.felt_act].copy())

    def interaction_torque(self) -> np.ndarray:
        """``T_int = K_s (θ_h − θ_R) + B_s (θ̇_h − θ̇_R)``: the strap tendons' length and
        velocity (as MuJoCo computed them at the current stage) through their spring–damper."""
        d = self.data
        return self.K * d.ten_length[:3] + self.B * d.ten_velocity[:3]

    def interaction_torque_now(self) -> np.ndarray:
        """T_int at the current state (after a step, MuJoCo's tendon values are those of
        its last RK4 stage, not of the state it advanced to: evaluated anew here)."""
        mj, d = self.mujoco, self.data
        mj.mj_fwdPosition(self.model, d)
        mj.mj_fwdVelocity(self.model, d)
        return self.interaction_torque()

    def gravity(self, theta: np.ndarray, chain: str = "human") -> np.ndarray:
        """``G(θ)`` of ``chain`` from MuJoCo: ``qfrc_bias`` at zero velocity (Newton–Euler),
        N·m."""
        mj, d = self.mujoco, self._scratch
        d.qpos[:] = 0.0
        d.qvel[:] = 0.0
        adr_q, adr_v = (self.h_q, self.h_v) if chain == "human" else (self.r_q, self.r_v)
        d.qpos[adr_q] = theta
        mj.mj_forward(self.model, d)
        return d.qfrc_bias[adr_v].copy()

    def mass_matrix(self, theta: np.ndarray, chain: str = "human") -> np.ndarray:
        """The chain's 3 × 3 block of MuJoCo's joint-space mass matrix at ``θ``."""
        mj, d = self.mujoco, self._scratch
        d.qpos[:] = 0.0
        adr_q, adr_v = (self.h_q, self.h_v) if chain == "human" else (self.r_q, self.r_v)
        d.qpos[adr_q] = theta
        mj.mj_forward(self.model, d)
        # column by column through mj_mulM (whose signature every MuJoCo 3–4 shares; the
        # dense mj_fullM's changed in 4.0)
        nv = self.model.nv
        full, e, col = np.zeros((nv, nv)), np.zeros(nv), np.zeros(nv)
        for i in range(nv):
            e[:] = 0.0
            e[i] = 1.0
            mj.mj_mulM(self.model, d, col, e)
            full[:, i] = col
        return full[np.ix_(adr_v, adr_v)]

    def human_torque(self, ref0: np.ndarray) -> np.ndarray:
        """``T_H`` at the current state and ``t`` with the reference ``ref0`` (9) there:
        the brain's motors plus the felt torque."""
        mj, d = self.mujoco, self.data
        mj.mj_fwdPosition(self.model, d)
        mj.mj_fwdVelocity(self.model, d)
        self._set_brain(d, ref0)
        out = d.ctrl[self.brain].copy()
        return out + d.act[self.felt_act] if self.with_robot else out

    def step(self, t: float, ref: np.ndarray, u: np.ndarray | None = None) -> None:
        """One control step from ``t``: ``plant_calls`` calls of ``substeps`` RK4 substeps
        each, with ``u`` (T_R) held and ``ref`` the step's reference table row (calls,
        9 (2 substeps + 1))."""
        mj, d, m = self.mujoco, self.data, self.model
        if self.with_robot:
            d.ctrl[self.motor] = u
        with _control_callback(mj, self._stage):
            for c in range(self.case.plant_calls):
                t0 = t + c * self.h_call
                self._t_call = t0
                self._ref_call = ref[c]
                for i in range(self.case.substeps):
                    d.time = t0 + i * self.dt  # exo's stage times, to the last bit
                    mj.mj_step(m, d)


# -- check (a): one control step from recorded states ---------------------------------------

def _exo_step(kernels, case: SimCase, xh, xr, tfelt, t: float, ref: np.ndarray, u):
    """exo's own plant over one control step (its ``plant_step`` kernel)."""
    ps = kernels.plant_step
    a, res = ps.arg, ps.res
    a["xh"][:], a["xr"][:], a["tfelt"][:], a["u"][:] = xh, xr, tfelt, u
    dt_call = case.control_step / case.plant_calls
    for c in range(case.plant_calls):
        a["t0"][:] = t + c * dt_call
        a["ref"][:] = ref[c]
        ps()
        a["xh"][:], a["xr"][:], a["tfelt"][:] = res["xh_next"], res["xr_next"], res["tfelt_next"]
    return (res["xh_next"].copy(), res["xr_next"].copy(), res["tfelt_next"].copy(),
            res["T_int"].copy())


def _per_joint_max(diffs: list[np.ndarray]) -> list[float]:
    return np.max(np.abs(np.asarray(diffs)), axis=0).tolist() if diffs else [0.0] * 3


def one_step_check(case: SimCase, series: dict[str, np.ndarray], kernels, every: int = 1,
                   plant: MujocoPlant | None = None) -> dict[str, Any]:
    """From every ``every``-th recorded state of a run of ``case`` (``series``: a run's,
    :mod:`exo.sim.h5io`), both engines integrate one control step with the recorded ``T_R``,
    and the end states are compared, per joint (max over the states checked):

    ``theta_h``, ``theta_r`` (rad), ``dtheta_h``, ``dtheta_r`` (rad/s), ``T_int`` and the
    felt torque ``T_felt`` (N·m): MuJoCo against exo's plant step from the same start;
    ``recorded_theta_h``, ``recorded_theta_r`` (rad), ``recorded_T_int`` (N·m): exo's step
    against the run's next row (how well the start was reconstructed).

    A run does not record the felt torque ``T̂_int`` (a state of the plant): it is
    recovered from the recorded ``T_H = M_h v + C_h θ̇_h + G_h + T̂_int`` with MuJoCo's own
    inverse dynamics.  ``kernels``: exo's (:func:`exo.nmpc.kernels.load_kernels`).
    """
    if every < 1:
        raise ExoError(f"every: must be at least 1 (got {every})", argument="every")
    n = len(series["t"])
    if n < 2:
        raise ExoError("crosscheck: the run has fewer than two recorded steps")
    if "T_R" not in series:
        raise ExoError("crosscheck: the run is of the human alone (no robot): simulate a "
                       "controller")
    plant = plant or MujocoPlant(case)
    load_case_constants(kernels, case)
    ks = np.arange(0, n - 1, every)
    refs = reference_table(case, ks)
    keys = ("theta_h", "theta_r", "dtheta_h", "dtheta_r", "T_int", "T_felt",
            "recorded_theta_h", "recorded_theta_r", "recorded_T_int")
    diffs: dict[str, list] = {k: [] for k in keys}
    dist_err, tint_start = [], []
    wall0 = time.perf_counter()
    for row, k in enumerate(ks):
        t = float(series["t"][k])
        xh = np.concatenate([series["theta_h"][k], series["dtheta_h"][k]])
        xr = np.concatenate([series["theta_r"][k], series["dtheta_r"][k]])
        ref = refs[row]
        plant.set_state(xh, xr, np.zeros(3), t)
        tfelt = series["T_H"][k] - plant.human_torque(ref[0, 0:9])
        plant.set_state(xh, xr, tfelt, t)
        tint_start.append(plant.interaction_torque_now() - series["T_int"][k])
        dist_err.append(disturbance(t, case.dist) - series["d"][k])
        plant.step(t, ref, series["T_R"][k])
        mxh, mxr, mfelt = plant.state()
        mtint = plant.interaction_torque_now()
        exh, exr, efelt, etint = _exo_step(kernels, case, xh, xr, tfelt, t, ref, series["T_R"][k])
        diffs["theta_h"].append(mxh[0:3] - exh[0:3])
        diffs["theta_r"].append(mxr[0:3] - exr[0:3])
        diffs["dtheta_h"].append(mxh[3:6] - exh[3:6])
        diffs["dtheta_r"].append(mxr[3:6] - exr[3:6])
        diffs["T_int"].append(mtint - etint)
        diffs["T_felt"].append(mfelt - efelt)
        diffs["recorded_theta_h"].append(exh[0:3] - series["theta_h"][k + 1])
        diffs["recorded_theta_r"].append(exr[0:3] - series["theta_r"][k + 1])
        diffs["recorded_T_int"].append(etint - series["T_int"][k + 1])
    out: dict[str, Any] = {"states": len(ks), "every": every,
                           "wall_time_s": time.perf_counter() - wall0,
                           "rk4_stages_per_step": plant.stages / max(len(ks), 1)}
    out.update({k: _per_joint_max(v) for k, v in diffs.items()})
    out["start_T_int"] = _per_joint_max(tint_start)  # MuJoCo's T_int vs the recorded one
    out["start_d"] = float(np.max(np.abs(dist_err)))
    return out


def model_check(case: SimCase, poses: np.ndarray, plant: MujocoPlant | None = None) -> dict:
    """MuJoCo's gravity vector (``qfrc_bias`` at rest) and mass matrix against exo's ``G``
    and ``M`` (:class:`exo.model.chain.Chain`) at ``poses`` (N × 3, rad), both chains: the
    largest absolute differences per joint (N·m) and over the matrix entries (kg m²)."""
    plant = plant or MujocoPlant(case)
    out: dict[str, Any] = {"poses": len(poses)}
    for c, params in (("human", case.human), ("robot", case.robot)):
        chain = Chain(params)
        g = [plant.gravity(q, c) - chain.G(q) for q in poses]
        mm = [np.max(np.abs(plant.mass_matrix(q, c) - chain.M(q))) for q in poses]
        out[f"G_{c}"] = _per_joint_max(g)
        out[f"M_{c}"] = float(np.max(mm))
        out[f"G_{c}_scale"] = float(np.max(np.abs([chain.G(q) for q in poses])))
    return out


# -- check (b): a closed loop stepping in MuJoCo ----------------------------------------------

def _series(n: int, parts: bool) -> dict[str, np.ndarray]:
    names = ("theta_h", "dtheta_h", "theta_r", "dtheta_r", "T_int", "T_intd", "F_int",
             "F_intd", "T_R", "T_H", "d", "theta_ref", *(("O", "P", "I") if parts else ()))
    rec = {k: np.full((n, 3), np.nan) for k in names}
    rec.update(solver_status=np.full(n, -1, np.int8), solver_iterations=np.zeros(n, np.int16),
               solver_time=np.full(n, np.nan), step_time=np.full(n, np.nan))
    return rec


def _outside(theta: np.ndarray, case: SimCase) -> bool:
    return not (np.all(np.isfinite(theta)) and np.all(case.lower <= theta)
                and np.all(theta <= case.upper))


def closed_loop(case: SimCase, controller: Controller | None) -> RunResult:
    """A run of ``case`` with the plant in MuJoCo: the controller reads MuJoCo's robot
    state, the straps' T_int and ``T_intd = −G_h(θ_R)`` with MuJoCo's gravity of the human
    chain, and its ``T_R`` is held over the step; ``controller=None``: the human alone
    (its own MuJoCo model).  The run starts as exo's does (the human on its reference, the
    robot at it plus the case's offset, the felt torque at T_int) and is recorded as
    :func:`exo.sim.simulator.simulate` records it, so :func:`exo.sim.metrics.run_metrics` applies."""
    plant = MujocoPlant(case, with_robot=controller is not None)
    n, h = case.n_steps, case.control_step
    refs = reference_table(case)
    xh = refs[0, 0, 0:6].copy()
    t_arr = np.arange(n) * h
    wall0 = time.perf_counter()
    if controller is None:
        rec = {k: np.full((n, 3), np.nan) for k in ("theta_h", "dtheta_h", "T_H", "theta_ref")}
        plant.set_state(xh)
        k = n
        for k in range(n):
            x, _, _ = plant.state()
            if _outside(x[0:3], case):
                break
            plant.data.time = t_arr[k]
            rec["theta_h"][k], rec["dtheta_h"][k] = x[0:3], x[3:6]
            rec["T_H"][k] = plant.human_torque(refs[k, 0, 0:9])
            rec["theta_ref"][k] = refs[k, 0, 0:3]
            plant.step(t_arr[k], refs[k])
        else:
            k = n
        series = {key: v[:k] for key, v in rec.items()} | {"t": t_arr[:k]}
        return RunResult(series, "ok" if k == n else "diverged", "", time.perf_counter() - wall0,
                         "none", {"engine": "mujoco"})
    xr = xh.copy()
    xr[0:3] += case.robot_offset
    plant.set_state(xh, xr, np.zeros(3))
    plant.mujoco.mj_forward(plant.model, plant.data)
    plant.set_state(xh, xr, plant.interaction_torque_now())
    controller.reset(case)
    parts = controller.last_parts is not None
    rec = _series(n, parts)
    tr_prev = np.zeros(3)
    consts = np.array([*case.body, h])
    lever = case.lever_arm
    k = n
    for k in range(n):
        xh, xr, _ = plant.state()
        if _outside(xh[0:3], case) or _outside(xr[0:3], case):
            break
        t = t_arr[k]
        plant.data.time = t
        tint = plant.interaction_torque_now()
        tintd = -plant.gravity(xr[0:3], "human")
        obs = Observation(t, np.concatenate((xr, tint, tintd, tr_prev, consts)),
                          tint / lever, tintd / lever)
        c0 = time.perf_counter()
        u = np.array(controller.step(obs), float)
        rec["step_time"][k] = time.perf_counter() - c0
        sol = controller.last_solve
        if sol is not None:
            rec["solver_status"][k], rec["solver_iterations"][k] = sol.status, sol.iterations
            rec["solver_time"][k] = sol.solve_time
        if parts:
            rec["O"][k], rec["P"][k], rec["I"][k] = controller.last_parts
        rec["theta_h"][k], rec["dtheta_h"][k] = xh[0:3], xh[3:6]
        rec["theta_r"][k], rec["dtheta_r"][k] = xr[0:3], xr[3:6]
        rec["T_int"][k], rec["T_intd"][k] = tint, tintd
        rec["F_int"][k], rec["F_intd"][k] = obs.fint, obs.fintd
        rec["T_R"][k] = u
        rec["T_H"][k] = plant.human_torque(refs[k, 0, 0:9])
        rec["d"][k] = disturbance(t, case.dist)
        rec["theta_ref"][k] = refs[k, 0, 0:3]
        plant.step(t, refs[k], u)
        tr_prev = u
    else:
        k = n
    series = {key: v[:k] for key, v in rec.items()} | {"t": t_arr[:k]}
    return RunResult(series, "ok" if k == n else "diverged", "", time.perf_counter() - wall0,
                     controller.name, {"engine": "mujoco", **controller.run_meta()})


COMPARED = ("relative_tracking_error", "rms_tracking_error", "human_torque_reduction_pct",
            "human_rms_torque", "human_rms_torque_alone")
"""The figures of merit the closed-loop check compares (:func:`exo.sim.metrics.run_metrics`)."""


def compare_runs(exo_metrics: dict, mj_metrics: dict, exo_run: dict[str, np.ndarray],
                 mj_run: dict[str, np.ndarray]) -> dict[str, Any]:
    """Per joint: each engine's figures of :data:`COMPARED` and their difference, and the
    largest difference of the runs' series over the steps both ran."""
    out: dict[str, Any] = {"exo": {k: exo_metrics.get(k) for k in COMPARED},
                           "mujoco": {k: mj_metrics.get(k) for k in COMPARED},
                           "outcome": {"exo": exo_metrics.get("outcome"),
                                       "mujoco": mj_metrics.get("outcome")}}
    out["difference"] = {k: (np.subtract(mj_metrics[k], exo_metrics[k]).tolist()
                             if exo_metrics.get(k) is not None and mj_metrics.get(k) is not None
                             else None) for k in COMPARED}
    n = min(len(exo_run["t"]), len(mj_run["t"]))
    out["steps"] = n
    out["series_max_difference"] = {
        k: _per_joint_max(list(mj_run[k][:n] - exo_run[k][:n]))
        for k in ("theta_h", "theta_r", "T_int", "T_R", "T_H") if k in exo_run and k in mj_run}
    return out
