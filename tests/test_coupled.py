"""The interaction-aware NMPC (exo/control/coupled.py): its prediction against the plant,
its Jacobian against finite differences, its solve against IPOPT, its observers, its QP
and its refusals."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import REPO, run_exo
from scipy.optimize import lsq_linear

from exo.control.coupled import CoupledController, CoupledSection
from exo.control.coupled_observers import HumanObserver
from exo.control.coupled_prediction import build_coupled_functions, compiled_calls
from exo.nmpc.solver import box_qp


class Replay:
    """The coupled NMPC until step ``k``; from there on the commands its solve at ``k``
    planned (its moves, then held), so the plant runs exactly what it predicted."""

    name, kernels, last_solve, last_parts = "replay", None, None, None

    def __init__(self, inner: CoupledController, k: int):
        self.inner, self.k = inner, k

    def reset(self, case) -> None:
        self.inner.reset(case)
        self.i, self.plan, self.pred = 0, None, None

    def step(self, obs):
        if self.i <= self.k:
            u = self.inner.step(obs)
            if self.i == self.k:
                self.pred = self.inner.predicted_error()
                moves = self.inner.z.reshape(-1, 3)
                self.plan = obs.tr_prev + np.cumsum(moves, axis=0)
        else:
            u = self.plan[min(self.i - self.k, len(self.plan) - 1)]
        self.i += 1
        return u

    def set_applied(self, u) -> None:
        pass

    def run_meta(self) -> dict:
        return {}


@pytest.fixture(scope="module")
def ideal_run(paper_cfg, kernels):
    """The ideal world, the person holding a half squat, the robot starting 2° off them on
    every joint (the straps loaded ~35 N·m): the coupled NMPC for 30 steps (its observers
    settled), then the commands its solve at step 30 planned."""
    import dataclasses

    from test_ff import Held

    from exo.sim.case import make_case
    from exo.sim.simulator import simulate

    case = make_case(paper_cfg, mass=75.0, height=1.75, cycle_time=1.0, trajectory=0,
                     control_step=0.002)
    case = dataclasses.replace(case, trajectory=Held(), duration=0.2,
                               robot_offset=np.radians([2.0, -2.0, 2.0]))
    ctl = CoupledController(CoupledSection(), paper_cfg.nmpc.du_max,
                            paper_cfg.nmpc.disturbance_observer, None)
    k = 30
    rep = Replay(ctl, k)
    res = simulate(case, rep, kernels)
    return rep, res, k, ctl


def test_prediction_matches_the_plant_under_its_own_commands(ideal_run):
    """With the plant the model (ideal world, the nominal person), the T_int − T_intd the
    NMPC predicts over its 30 ms horizon is what the plant then does under the commands it
    planned, while T_int itself moves by ~23 N·m.  The model takes the person for a motion
    source; the plant's person answers the straps (its brain cancels the torque it feels
    2 ms late, then its PD pulls it back): measured 0.60 N·m at most (2.6 % of the change;
    the 40 ms horizon's gentler plan, 20 N·m of change: 0.26 N·m, of which 0.11 N·m was
    the person's state estimate at step 30; the integration is fine: 8 substeps instead of
    2 move it by < 0.02 N·m).  That omission grows with how hard the plan pulls on the
    straps, so the bound is relative: within 4 % of the change (1.5 × the measured 2.6 %),
    which holding T_int at its measured value (the paper expert's assumption) misses
    entirely."""
    rep, res, k, ctl = ideal_run
    s = res.series
    err = s["T_int"] - s["T_intd"]
    P = ctl.P
    plant = err[k + 1:k + 1 + P]
    diff = np.abs(rep.pred - plant).max()
    change = np.abs(s["T_int"][k] - s["T_int"][k + 1:k + 1 + P]).max()
    assert res.outcome == "ok"
    assert change > 10.0, change
    assert diff < 0.04 * change, (diff, change)


def test_jacobian_matches_finite_differences(ideal_run):
    """∂r/∂z by the tangents through every step against central differences (step 1e-5
    N·m: truncation ~1e-10 relative, rounding ~1e-11 / 1e-5)."""
    _, _, _, ctl = ideal_run
    ctl.load_problem()  # the calls are shared with other controllers of this structure
    rj = ctl._rj
    z0 = ctl.z.copy()
    rj.arg["z"][:] = z0
    rj()
    J = rj.res["J"].reshape(-1, z0.size, order="F").copy()
    fd = np.zeros_like(J)
    for i in range(z0.size):
        for sign in (1, -1):
            z = z0.copy()
            z[i] += sign * 1e-5
            rj.arg["z"][:] = z
            rj()
            fd[:, i] += sign * rj.res["r"] / 2e-5
    rj.arg["z"][:] = z0
    assert np.abs(J - fd).max() <= 1e-5 * max(1.0, np.abs(J).max())


@pytest.mark.parametrize("du_max", [5.0, 0.05])
def test_solve_agrees_with_ipopt(ideal_run, du_max):
    """The Gauss–Newton solve at a visited state against IPOPT (exact Hessian) on the same
    residual, with the move bound inactive (5 N·m) and active (0.05 N·m): the first move
    within 1e-6 N·m."""
    import casadi as ca

    from exo.nmpc.solver import gauss_newton

    _, _, _, ctl = ideal_run
    ctl.load_problem()
    rj = ctl._rj
    fn = build_coupled_functions(ctl.M, ctl.P, ctl.d, ctl.section.substeps)[0]
    args = {n: np.array(rj.arg[n]) for n in fn.name_in()}
    z = ca.MX.sym("z", 3 * ctl.M)
    r = fn(*[z if n == "z" else args[n] for n in fn.name_in()])[0]
    nlp = ca.nlpsol("ref", "ipopt", {"x": z, "f": ca.sumsqr(r)},
                    {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-14,
                     "ipopt.sb": "yes"})
    ref = np.array(nlp(x0=0, lbx=-du_max, ubx=du_max)["x"]).ravel()
    got, _, _, status = gauss_newton(ctl._eval, np.zeros(3 * ctl.M), du_max, 1e-12, 50,
                                     qp=ctl._qp)
    rj.arg["z"][:] = ctl.z
    assert status == 0
    assert np.abs(got[0:3] - ref[0:3]).max() <= 1e-6
    if du_max == ctl.du_max:  # the C step solved this very problem in the run
        assert np.abs(ctl.z[0:3] - ref[0:3]).max() <= 1e-6
    if du_max < 1:
        assert np.isclose(np.abs(got).max(), du_max)  # the bound is active there


def _engines(cfg, name: str, kernels):
    """One 0.4 s run of ``name`` (80 kg / 1.90 m, a 1.25 s squat with the disturbance) in
    three ways: the Python reference step in the Python loop, the C step in the Python
    loop, the C step in the compiled loop."""
    import dataclasses

    from exo.config.registry import make_controller
    from exo.sim.case import make_case
    from exo.sim.simulator import simulate

    case = make_case(cfg, mass=80.0, height=1.90, cycle_time=1.25, trajectory=25,
                     control_step=0.002, disturbance=True)
    case = dataclasses.replace(case, duration=0.4)
    runs = {}
    for mode in ("reference", "python", "compiled"):
        ctl = make_controller(name, cfg, kernels)
        getattr(ctl, "base", ctl).use_c = mode != "reference"
        runs[mode] = simulate(case, ctl, kernels,
                              engine="compiled" if mode == "compiled" else "python")
        assert runs[mode].outcome == "ok", (mode, runs[mode].reason)
    return runs


@pytest.mark.parametrize("config, name, sets", [
    ("paper.yaml", "coupled", []),
    ("realistic.yaml", "coupled", []),
    ("realistic.yaml", "coupled+pi", []),
    # two steps of delay and a torque limit the knee and hip reach (T_R up to 179 N·m); a
    # 40 ms horizon, since 30 ms is 4 steps at the config's 8 ms, short of 2 + 3 moves
    ("realistic.yaml", "coupled", ["world.actuation.delay_steps=2",
                                   "world.actuation.torque_limit=[40, 60, 60]",
                                   "coupled.horizon=0.04"])])
def test_c_step_is_the_python_step(config, name, sets, kernels):
    """``csrc/coupled.c`` against the Python reference it ports, in the ideal world (the
    person's filters and the offset-free estimate) and the realistic one (the joint Kalman
    filter, the delay line and the lag): the same iterations at every step and T_R within
    1e-8 N·m (the same arithmetic in another order, numpy's sums against C loops, ~1e-16
    relative, carried through 200 closed-loop steps: measured 5e-11); and the compiled
    loop, which calls the same C step through its node, bit for bit the Python loop's."""
    from exo.pipeline.load import load_config

    runs = _engines(load_config(REPO / "configs" / config, sets), name, kernels)
    ref, py, co = (runs[m].series for m in ("reference", "python", "compiled"))
    assert np.array_equal(ref["solver_iterations"], py["solver_iterations"])
    assert np.abs(ref["T_R"] - py["T_R"]).max() <= 1e-8
    for key in ("T_R", "T_int", "theta_r", "solver_iterations", "solver_status"):
        assert np.array_equal(py[key], co[key]), key


def test_box_qp_in_python_and_c_agree_with_bvls():
    """The active-set QP (numpy and csrc/boxqp.h) against SciPy's BVLS on random convex
    box QPs with bounds active and inactive: the same minimiser to rounding."""
    qp_c = compiled_calls(1, 2, 0, 1)[2]
    rng = np.random.default_rng(0)
    for _ in range(200):
        J, r = rng.normal(size=(30, 9)), rng.normal(size=30) * rng.uniform(0.1, 10)
        lb, ub = -rng.uniform(0, 2, 9), rng.uniform(0, 2, 9)
        ref = lsq_linear(J, -r, bounds=(lb, ub), method="bvls", tol=1e-14).x
        for qp in (box_qp, qp_c):
            assert np.abs(qp(J.T @ J, J.T @ r, lb, ub) - ref).max() < 1e-9


def test_human_observer_converges_and_reads_the_person_within_the_encoder():
    """A person moving at constant acceleration, the robot on its own sinusoid, the cuff
    torque exact and the robot's angle through a 14-bit encoder: the estimate of the
    person's angle settles within the encoder's resolution (what K_s times the angle's
    rounding error can hide), its velocity and acceleration to the model's."""
    h, K, B = 0.002, np.array([1000.0, 1000.0, 1000.0]), np.array([200.0, 100.0, 100.0])
    obs = HumanObserver(np.concatenate([K, B]), h, jerk=2000.0, noise=0.5)
    q = 2 * np.pi / 2**14
    a = np.array([1.5, -3.0, 2.0])
    for k in range(1000):
        t = k * h
        th = np.array([1.5, 0.2, -0.3]) + 0.1 * t + 0.5 * a * t * t
        v = 0.1 + a * t
        thr = th - 0.01 + 0.005 * np.sin(7 * t)
        vr = v + 0.035 * np.cos(7 * t)
        tint = K * (th - thr) + B * (v - vr)
        est = obs.update(np.round(thr / q) * q, vr, tint).reshape(3, 3)
    assert np.abs(est[0] - th).max() <= q
    assert np.abs(est[1] - v).max() <= 0.05
    assert np.abs(est[2] - a).max() <= 0.5


def test_joint_observer_reads_robot_and_person_through_a_quantised_encoder(paper_cfg):
    """The ideal world but for a 14-bit encoder and a 50 Hz filtered difference as the
    velocity sensor: the joint observer (encoder angle and cuff torque, never the sensor's
    velocity) holds the robot's angle within the encoder's rounding (resolution / √12 RMS)
    and reads the person's angle from the straps within the encoder's resolution, RMS over
    0.2–0.8 s of a squat (measured 0.05–0.08 mrad against 0.38 mrad; 0.10–0.17 with the old
    white acceleration of 1.0)."""
    import dataclasses

    from exo.pipeline.load import load_config
    from exo.sim.case import make_case
    from exo.sim.simulator import simulate

    cfg = load_config(REPO / "configs" / "paper.yaml",
                      ["world.sensing.encoder_bits=14", "world.sensing.velocity=difference",
                       "world.sensing.velocity_cutoff_hz=50"])
    case = make_case(cfg, mass=80.0, height=1.90, cycle_time=1.75, trajectory=25,
                     control_step=0.002, disturbance=True)
    case = dataclasses.replace(case, duration=0.8)
    ctl = CoupledController(CoupledSection(), cfg.nmpc.du_max, cfg.nmpc.disturbance_observer,
                            cfg.world)
    seen = []
    step = ctl.step

    def logged(obs, applied=None):
        u = step(obs, applied)
        seen.append(ctl.last_estimate())
        return u

    ctl.step = logged  # the Python loop calls it (the compiled one calls the C step)
    res = simulate(case, ctl, engine="python")
    assert res.outcome == "ok" and ctl.joint is not None
    est, s = np.array(seen), res.series
    k = slice(100, len(est))
    q = 2 * np.pi / 2**14

    def rms(a):
        return np.sqrt((a[k] ** 2).mean(axis=0))

    assert np.all(rms(est[:, 0:3] - s["theta_r"]) <= q / np.sqrt(12) * 1.2)
    assert np.all(rms(est[:, 6:9] - s["theta_h"]) <= q)


@pytest.mark.parametrize("robot_accel", [None, 1.0])
def test_joint_observer_follows_the_disturbance(robot_accel):
    """The ideal world but for a 14-bit encoder and a filtered difference as the velocity
    (no model error, friction, sensor noise or lag: the disturbance estimate has d(t) alone
    to explain, as −d), a 37.8 kg / 1.45 m body under the paper's disturbance × 3 (15 sin t
    + 0.6 sin 1000t N·m on every robot joint).  With the default white acceleration
    (0.001) RMS(d̂ + d) over 0.4–1.75 s is within 0.15 of RMS d at every joint (measured
    0.068 / 0.052 / 0.038, of which ≈ 0.034 is the 1000 rad/s term no estimate at 2 ms
    follows; the bound leaves twice the ankle's for another platform's rounding through a
    closed loop).  With the old 1.0 the filter explains the robot's acceleration as noise
    instead and the ankle's estimate lags: between 0.35 and 0.8 of RMS d (measured 0.50,
    knee 0.28, hip 0.12; the upper bound rules out an estimate that is simply lost).  That
    lag was the cause of the expert's misses in the realistic world (docs/results.md)."""
    from exo.pipeline.load import load_config
    from exo.sim.case import make_case
    from exo.sim.simulator import simulate

    sets = ["world.sensing.encoder_bits=14", "world.sensing.velocity=difference",
            "world.sensing.velocity_cutoff_hz=50"]
    if robot_accel is not None:
        sets.append(f"coupled.robot_accel={robot_accel}")
    cfg = load_config(REPO / "configs" / "paper.yaml", sets)
    assert robot_accel is not None or cfg.coupled.robot_accel == 0.001
    case = make_case(cfg, mass=37.8, height=1.45, cycle_time=1.75, trajectory=25,
                     control_step=0.002, disturbance=True, disturbance_scale=3.0)
    ctl = CoupledController(cfg.coupled, cfg.nmpc.du_max, cfg.nmpc.disturbance_observer,
                            cfg.world)
    seen = []
    step = ctl.step

    def logged(obs, applied=None):
        u = step(obs, applied)
        seen.append((obs.t, ctl.last_disturbance()))
        return u

    ctl.step = logged  # the Python loop calls it (the compiled one calls the C step)
    res = simulate(case, ctl, engine="python")
    assert res.outcome == "ok" and ctl.joint is not None
    t = np.array([a for a, _ in seen])
    dhat = np.array([b for _, b in seen])
    d = sum(a * np.sin(w * t + ph) for a, w, ph in case.dist.reshape(-1, 3))
    k = t >= 0.4
    rel = np.sqrt(((dhat[k] + d[k, None]) ** 2).mean(axis=0)) / np.sqrt((d[k] ** 2).mean())
    if robot_accel is None:
        assert np.all(rel <= 0.15), rel
    else:
        assert 0.35 < rel[0] < 0.8, rel


def test_an_undetectable_disturbance_estimate_is_refused(root):
    """An offset-free estimate on three joints from the ankle's angle alone is not
    detectable (its least-squares update is singular: the C step would go on without it,
    the Python one would raise mid-run): one error line naming the field, exit 2, no run
    written."""
    p = run_exo("simulate", "--controller", "coupled", "--set",
                "nmpc.disturbance_observer.outputs=[ankle_angle]", root=root)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and lines[0].startswith("error: nmpc.disturbance_observer"), p.stderr
    assert not any((root / "simulate").glob("*/summary.json"))


@pytest.mark.parametrize("setting, field", [
    ("coupled.horizon=0.004", "coupled.horizon"),
    ("coupled.horizon=0.45", "coupled.horizon"),
])
def test_bad_horizon_is_one_line_and_writes_nothing(root, setting, field):
    """A horizon that does not reach past the loop delay and the moves, or one beyond the
    generated prediction's bound (200 steps, here at a 2 ms step): one error line naming
    the field, exit 2, no artifact."""
    p = run_exo("simulate", "--config", str(REPO / "configs" / "realistic.yaml"),
                "--controller", "coupled", "--set", setting, root=root)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(f"error: {field}"), p.stderr
    assert not (root / "simulate").exists()


def test_gen_data_with_the_coupled_expert_records_its_torques(root):
    """``dataset.expert: coupled``: gen-data's targets are the coupled NMPC's torques on
    the planned case (one rollout, simulated again here; float32 storage of 10–100 N·m
    torques: 1e-5 relative), and the dataset is another artifact than the paper
    expert's (the expert and its section are in the key)."""
    import h5py

    from exo.config.registry import make_controller
    from exo.data.plan import plan
    from exo.learn.rollouts import run_case
    from exo.pipeline.keys import data_key
    from exo.pipeline.load import load_config
    from exo.sim.simulator import simulate

    sets = ["dataset.trajectories=[0]", "dataset.bodies=[{mass: 60.0, height: 1.65}]",
            "dataset.control_steps=[0.002]", "dataset.expert=coupled"]
    p = run_exo("gen-data", "--config", str(REPO / "configs" / "smoke.yaml"),
                *(a for s in sets for a in ("--set", s)), root=root)
    assert p.returncode == 0, p.stderr
    cfg = load_config(REPO / "configs" / "smoke.yaml", sets)
    assert data_key(cfg) != data_key(load_config(REPO / "configs" / "smoke.yaml", sets[:-1]))
    with h5py.File(root / "gen-data" / data_key(cfg) / "dataset.h5") as f:
        assert f.attrs["driver"] == "coupled"
        target = f["samples"]["T_R"][()]
    (spec,) = plan(cfg)
    run = simulate(run_case(cfg, spec), make_controller("coupled", cfg, None))
    np.testing.assert_allclose(target, run.series["T_R"], rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("config", ["paper.yaml", "realistic.yaml"])
def test_labels_of_the_coupled_expert_in_the_compiled_loop(config, kernels):
    """DAgger's labeller with the coupled NMPC as the expert (the PI drives), in the ideal
    world and in a drawn realistic one: the compiled loop's labels are the Python loop's
    bit for bit, and they are the coupled NMPC's answers along what the driver's run
    sensed (the same world draw: its sensed state and T_int, its target T_intd), replayed
    here by its Python reference step with the driver's torque as the previous one
    (within 1e-8 N·m, as the C step is to it)."""
    import dataclasses

    from exo.config.registry import make_controller
    from exo.hybrid.labels import ExpertLabels
    from exo.pipeline.load import load_config
    from exo.sim.case import make_case
    from exo.sim.protocol import Observation
    from exo.sim.simulator import simulate

    paper_cfg = load_config(REPO / "configs" / config)
    case = make_case(paper_cfg, mass=75.0, height=1.75, cycle_time=1.5, trajectory=0,
                     control_step=0.002, disturbance=True)
    case = dataclasses.replace(case, duration=0.3)
    labels, runs = {}, {}
    for engine in ("python", "compiled"):
        ctl = ExpertLabels(make_controller("pi", paper_cfg, kernels),
                           make_controller("coupled", paper_cfg, kernels))
        runs[engine] = simulate(case, ctl, kernels, engine=engine)
        labels[engine] = ctl.labels.copy()
    assert ctl.name == "pi (labelled by coupled)"
    np.testing.assert_array_equal(labels["python"], labels["compiled"])
    s = runs["compiled"].series
    ref = make_controller("coupled", paper_cfg, kernels)
    ref.use_c = False
    ref.reset(case)
    lever = np.asarray(case.lever_arm)
    sensed = ("theta_r_s", "dtheta_r_s", "T_int_s") if "theta_r_s" in s else (
        "theta_r", "dtheta_r", "T_int")
    for k in range(len(s["T_R"])):
        prev = s["T_R"][k - 1] if k else np.zeros(3)
        obs = Observation.make(k * case.control_step, *(s[key][k] for key in sensed),
                               s["T_intd"][k], prev, lever, (75.0, 1.75), case.control_step)
        assert np.abs(ref.step(obs) - labels["compiled"][k]).max() <= 1e-8, k


@pytest.mark.parametrize("du_max", [5.0, 0.05])
def test_solve_agrees_with_fatrop_on_the_multiple_shooting_problem(ideal_run, du_max):
    """The same control problem written independently, as a multiple-shooting optimal
    control problem (the robot's state and the command per stage, the moves as controls,
    zero after the third, the dynamics as constraints, built from ``imex_step``, not from
    the condensed residual), solved by CasADi's structure-exploiting FATROP: its first move
    is the Gauss–Newton solve's within 1e-6 N·m, the move bound inactive and active.  (The
    ideal world: no delay, no lag.)"""
    import casadi as ca

    from exo.control.coupled_prediction import imex_step, strap_torque
    from exo.model.dynamics import desired_interaction_torque
    from exo.nmpc.solver import gauss_newton

    _, _, _, ctl = ideal_run
    assert ctl.d == 0
    ctl.load_problem()
    a = {n: np.array(v) for n, v in ctl._rj.arg.items()}
    h, n_sub, P, M = float(a["h"][0]), ctl.section.substeps, ctl.P, ctl.M
    wf, rm = a["wf"], float(a["rm"][0])
    xx, tt, t0 = ca.SX.sym("x", 6), ca.SX.sym("tau", 3), ca.SX.sym("t0")
    y = xx
    for i in range(n_sub):
        y = imex_step(y, tt, ca.DM(a["hum"]), t0 + i * h / n_sub, ca.DM(a["pr"]),
                      ca.DM(a["strap"]), h / n_sub)
    step = ca.Function("step", [xx, tt, t0], [y])
    opti = ca.Opti()  # per stage its state (robot, command), then its move: FATROP's order
    ss, zs = [opti.variable(9)], []
    opti.subject_to(ss[0] == np.concatenate([a["x0"], a["uprev"]]))
    cost = 0
    for j in range(P):
        z = opti.variable(3)
        zs.append(z)
        nxt = opti.variable(9)
        s_j = ss[j]
        opti.subject_to(nxt == ca.vertcat(step(s_j[0:6], s_j[6:9] + z + a["dh"], j * h),
                                          s_j[6:9] + z))
        if j < M:
            opti.subject_to(opti.bounded(-du_max, z, du_max))
            cost += rm**2 * ca.sumsqr(z)
        else:
            opti.subject_to(z == 0)
        ss.append(nxt)
        err = (strap_torque(nxt[0:6], a["hum"], (j + 1) * h, a["strap"])
               - desired_interaction_torque(nxt[0:3], a["ph"]))
        cost += ca.sumsqr(wf * err)
    opti.minimize(cost)
    opti.solver("fatrop", {"structure_detection": "auto", "expand": True, "print_time": False,
                           "fatrop.print_level": 0, "fatrop.tol": 1e-12})
    sol = opti.solve()
    first = np.array(sol.value(zs[0])).ravel()
    got, _, _, status = gauss_newton(ctl._eval, np.zeros(3 * M), du_max, 1e-12, 50, qp=ctl._qp)
    ctl._rj.arg["z"][:] = ctl.z
    assert status == 0
    assert np.abs(got[0:3] - first).max() <= 1e-6, (got[0:3], first)
