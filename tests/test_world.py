"""The world as it is (exo.model.world): a plant that differs from the controllers' model.

Each model is checked against something independent: the sensors against their closed
forms, the world kernel's lagged torque against CVODES with the lag as an ODE state, the
delay against the commands it was given, the default against the runs recorded before the
world existed (tests/data/ideal_runs.npz, tests/make_ideal_fixture.py)."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from conftest import REPO, run_exo

from exo.config.cache_keys import stage_config
from exo.config.registry import make_controller
from exo.model.chain import chain_functions
from exo.model.dynamics import build_world_step, coupled_rhs_expr, friction_torque, ref_points
from exo.model.world import (
    EFFECTS,
    Actuator,
    ActuatorModel,
    Sensors,
    active_effects,
    draw_world,
    effect_alone,
    lag_coefficients,
)
from exo.pipeline.load import load_config, validate
from exo.pipeline.stage_graph import EVAL_READS, GEN_DATA, PLANT_READS
from exo.sim.case import make_case
from exo.sim.metrics import rms
from exo.sim.simulator import simulate

FIXTURE = REPO / "tests" / "data" / "ideal_runs.npz"


def _with_world(cfg, world: dict | None):
    d = cfg.model_dump(mode="json")
    d["world"] = world
    return validate(d)


# -- the default is today's world -------------------------------------------------------


def test_no_world_gives_the_recorded_runs(paper_cfg):
    """NMPC, NMPC + PI and a hybrid on one case, as computed before the world model was
    written (on another machine): every series within 1e-6 of its largest value.  On the
    recording machine they were equal to the last bit; on an AVX2-only one (numpy's SIMD
    target X86_V3, no AVX-512) they differ by up to 4e-9 N·m in the NMPC's T_R and
    8e-5 N·m of 139 in NMPC + PI's (whose move bound and saturation amplify last bits), so
    1e-6 relative holds on both and still catches any change of the model or the loop
    (those move the series by far more: a different strap, 1e-2)."""
    from make_ideal_fixture import fixture_runs

    got = fixture_runs(paper_cfg)
    want = np.load(FIXTURE)
    for key in want.files:
        scale = float(np.nanmax(np.abs(want[key])))
        np.testing.assert_allclose(got[key], want[key], rtol=0, atol=1e-6 * scale, err_msg=key)


def test_an_empty_world_is_the_ideal_one_to_rounding(paper_cfg):
    """``world: {}`` runs the world kernel (lag, friction, sensors all off): the same
    plant in other operations.  The tolerance: rounding (1e-16) amplified by the closed
    loop; NMPC + PI's PI integrates it, measured 1e-7 N·m on T_R.  Both on this machine
    (the recorded fixture comes from another, whose last bits differ: see above)."""
    from make_ideal_fixture import fixture_runs

    ideal = fixture_runs(paper_cfg)
    world = fixture_runs(_with_world(paper_cfg, {}))
    for key in ideal:
        assert np.allclose(world[key], ideal[key], atol=1e-5, rtol=0), key


PAPER_GEN_DATA_KEY = "fbdbcadbe4bc20ff"
"""configs/paper.yaml's gen-data key (its cached dataset's) since the numerics changed
(exo.config.cache_keys.NUMERICS = 2; 73cce2136268b806 before, the same with or without the world
fields); a change to paper.yaml or to NUMERICS moves it, and then this value with it, on
purpose."""


def test_a_null_world_is_left_out_of_every_key(paper_cfg):
    """Adding ``world`` (and the fields that mean nothing without one) to what the stages
    read keeps every earlier artifact's key; a world, or the NMPC's actuator model in one,
    moves it."""
    assert GEN_DATA.key(paper_cfg) == PAPER_GEN_DATA_KEY
    none = load_config(REPO / "configs" / "paper.yaml", ["nmpc.actuator_model=none"])
    assert GEN_DATA.key(none) == PAPER_GEN_DATA_KEY  # no world: the model is moot
    assert "world" in EVAL_READS and "world" in PLANT_READS
    real = _with_world(paper_cfg, {"sensing": {"torque_noise": 0.5}})
    assert GEN_DATA.key(real) != GEN_DATA.key(paper_cfg)
    real_none = _with_world(none, {"sensing": {"torque_noise": 0.5}})
    assert GEN_DATA.key(real_none) != GEN_DATA.key(real)
    studied = _with_world(paper_cfg, {"sensing": {"torque_noise": 0.5},
                                      "study": {"sensitivity": False}})
    assert GEN_DATA.key(studied) == GEN_DATA.key(real)  # evaluate's alone
    assert stage_config(real, ("world",))["world_draws"] >= 1


# -- sensors against their closed forms -------------------------------------------------


def _draw(paper_cfg, world: dict, key: str = "k"):
    cfg = _with_world(paper_cfg, world)
    case = make_case(cfg, mass=75.0, height=1.75, cycle_time=2.0, trajectory=0,
                     control_step=cfg.simulate.control_step)
    return case, draw_world(cfg.world, key, case.human, case.robot, case.strap)


def test_encoder_quantization_step(paper_cfg):
    _, w = _draw(paper_cfg, {"sensing": {"encoder_bits": 12}})
    s = Sensors(w, 0.002)
    q = 2 * np.pi / 4096
    theta = np.random.default_rng(0).uniform(-2, 2, (1000, 3))
    out = np.array([s.quantize(t) for t in theta])
    assert np.allclose(out / q, np.round(out / q), atol=1e-9)  # on the grid
    assert np.max(np.abs(out - theta)) <= q / 2 + 1e-12  # the nearest grid point


def test_velocity_filter_gain_at_one_frequency(paper_cfg):
    """Backward difference through y += a (x − y): |H(e^{jωh})| = |(1 − z⁻¹)/h · a / (1 −
    (1 − a) z⁻¹)| at z = e^{jωh}; measured on a long sine after the transient."""
    h, fc, f = 0.002, 50.0, 20.0
    _, w = _draw(paper_cfg, {"sensing": {"velocity": "difference", "velocity_cutoff_hz": fc}})
    s = Sensors(w, h)
    s.reset(np.zeros(3), np.zeros(3))
    n = 5000
    t = np.arange(n) * h
    theta = np.sin(2 * np.pi * f * t)
    vel = np.array([s.read(np.full(3, th), np.zeros(3), np.zeros(3))[1][0] for th in theta])
    a = 1 - np.exp(-2 * np.pi * fc * h)
    z = np.exp(1j * 2 * np.pi * f * h)
    H = (1 - 1 / z) / h * a / (1 - (1 - a) / z)
    tail = slice(n // 2, n)
    # amplitude of the steady response by least squares on sin and cos
    A = np.column_stack([np.sin(2 * np.pi * f * t[tail]), np.cos(2 * np.pi * f * t[tail])])
    amp = np.hypot(*np.linalg.lstsq(A, vel[tail], rcond=None)[0])
    assert amp == pytest.approx(abs(H), rel=1e-6)


def test_torque_noise_sigma_and_bias(paper_cfg):
    """σ over 10⁵ samples within three standard errors of the set value (the SE of a
    sample σ is σ/√(2n)); the mean is the bias within three SE (σ/√n)."""
    sigma, bias, n = 0.5, 0.3, 100_000
    _, w = _draw(paper_cfg, {"sensing": {"torque_noise": sigma, "torque_bias": bias}})
    s = Sensors(w, 0.002)
    s.reset(np.zeros(3), np.full(3, 10.0))
    x = np.array([s.read(np.zeros(3), np.zeros(3), np.full(3, 10.0))[2] for _ in range(n)]) - 10.0
    assert np.all(np.abs(x.std(axis=0) - sigma) < 3 * sigma / np.sqrt(2 * n))
    assert np.all(np.abs(x.mean(axis=0) - bias) < 3 * sigma / np.sqrt(n))


def test_lever_arm_error_scales_the_read_torque(paper_cfg):
    _, w = _draw(paper_cfg, {"straps": {"lever_arm_factor": 1.25}})
    s = Sensors(w, 0.002)
    s.reset(np.zeros(3), np.full(3, 10.0))
    assert np.allclose(s.read(np.zeros(3), np.zeros(3), np.full(3, 10.0))[2], 8.0)


# -- actuation ---------------------------------------------------------------------------


def test_lagged_torque_after_a_step_is_one_minus_exp(paper_cfg):
    """The actuator's applied torque after plant calls of dt under a unit step command is
    1 − e^(−t/τ) (closed form, so to rounding)."""
    tau, dt = 0.005, 0.0005
    _, w = _draw(paper_cfg, {"actuation": {"lag": tau}})
    act = Actuator(w)
    c = act.command(np.ones(3))
    got = []
    for _ in range(40):
        act.advance(c, dt)
        got.append(act.applied[0])
    t = dt * np.arange(1, 41)
    assert np.allclose(got, 1 - np.exp(-t / tau), atol=1e-14)


def test_world_kernel_integrates_the_lag_like_cvodes(paper_cfg):
    """One world plant call against CVODES on the same coupled ODE with the applied torque
    as a state, dT/dt = (u − T)/τ, plus joint friction: RK4 at the kernel's substep agrees
    to its own truncation error.  The call is 0.1 ms (25 µs substeps): the straps' fast
    mode (B_s / I_R ~ 6000 1/s) then costs RK4 8e-8 rad/s (measured); at the loop's own
    0.5 ms calls RK4's truncation on that mode alone is 5e-5 rad/s, lag or no lag."""
    cfg = paper_cfg
    substeps = cfg.simulation.substeps
    case = make_case(cfg, mass=75.0, height=1.75, cycle_time=2.0, trajectory=0, disturbance=True,
                     control_step=cfg.simulate.control_step)
    ws = build_world_step(substeps)
    h = 0.0001
    t_ref = np.arange(ref_points(substeps)) * h / (2 * substeps)
    th, thd, thdd = case.trajectory.evaluate(t_ref)
    ref = np.concatenate([th, thd, thdd], axis=1).ravel()
    xh = np.concatenate([th[0], thd[0]])
    xr = xh + np.array([0.01, -0.01, 0.02, 0.1, -0.2, 0.1])
    felt = np.zeros(3)
    u, ta0, tau = np.array([20.0, -10.0, 5.0]), np.array([0.0, 2.0, -1.0]), 0.004
    fric = np.array([0.3, 0.3, 0.3, 1.5, 1.5, 1.5, 0.02])
    out = ws(xh, xr, felt, 0.0, h, ref, u, ta0, np.full(3, 1 / tau), fric, case.human.vector(),
             case.robot.vector(), case.strap, case.brain, case.sensing_delay, case.dist)
    x_kernel = np.concatenate([np.array(out[0]).ravel(), np.array(out[1]).ravel()])

    # the reference (θ, θ̇, θ̈) as a function of time: the polynomial through the samples
    # the kernel saw (so both see the same reference at every RK4 stage time)
    tt = ca.SX.sym("t")
    X = ca.SX.sym("x", 18)  # (x_h, x_R, T̂_int, T_applied)
    samples = np.concatenate([th, thd, thdd], axis=1)
    coeffs = [np.polyfit(t_ref / h, samples[:, i], len(t_ref) - 1) for i in range(9)]
    r_expr = ca.vertcat(*[ca.polyval(ca.DM(c), tt / h) for c in coeffs])
    Ta = X[15:18]
    fx = coupled_rhs_expr(X[0:15], tt, Ta - friction_torque(X[9:12], fric), r_expr,
                          case.human.vector(), case.robot.vector(), case.strap, case.brain,
                          case.sensing_delay, case.dist)
    ode = {"x": X, "t": tt, "ode": ca.vertcat(fx, (u - Ta) / tau)}
    integ = ca.integrator("ref", "cvodes", ode, 0.0, h, {"abstol": 1e-12, "reltol": 1e-12})
    x_ref = np.array(integ(x0=np.concatenate([xh, xr, felt, ta0]))["xf"]).ravel()
    assert np.max(np.abs(x_kernel - x_ref[0:12])) < 1e-6


def test_a_delay_of_k_steps_shifts_the_applied_torque_by_k(paper_cfg):
    class Script:
        """Sends a known sequence of commands, whatever it sees."""

        name, kernels, last_solve, last_parts = "script", None, None, None

        def __init__(self, seq):
            self.seq, self.k = seq, 0

        def reset(self, case):
            self.k = 0

        def step(self, obs):
            u = self.seq[self.k]
            self.k += 1
            return u

        def set_applied(self, u):
            pass

        def run_meta(self):
            return {}

    seq = np.random.default_rng(3).uniform(-3, 3, (400, 3))
    for k in (0, 1, 2):
        cfg = _with_world(paper_cfg, {"actuation": {"delay_steps": k}})
        case = dataclasses.replace(make_case(cfg, mass=75.0, height=1.75, cycle_time=2.0,
                                             trajectory=0, control_step=cfg.simulate.control_step),
                                             duration=0.2)
        run = simulate(case, Script(seq))
        applied, sent = run.series["T_applied"], run.series["T_R"]
        assert np.array_equal(applied[k:], sent[:len(sent) - k])
        assert not np.any(applied[:k])


def test_friction_opposes_the_velocity():
    v = ca.SX.sym("v", 3)
    fric = np.array([0.2, 0.3, 0.4, 1.0, 2.0, 0.5, 0.02])
    f = ca.Function("f", [v], [friction_torque(v, fric)])
    for vel in np.random.default_rng(1).normal(0, 0.5, (200, 3)):
        ft = np.array(f(vel)).ravel()
        assert np.all(ft * vel > 0)
        assert np.allclose(np.abs(ft), fric[0:3] * np.abs(vel)
                           + fric[3:6] * np.tanh(np.abs(vel) / fric[6]))


def test_actuator_model_matches_the_plants_actuator(paper_cfg):
    """What the NMPC's model says of the actuation equals what the plant's actuator does
    with the same commands, step by step from a run's start: the torque on the joints, the
    mean over the last step (against the closed form of the lag over a step), and, through
    the delay, the torque the joints will have when the next command takes over."""
    h, d = 0.002, 2
    tau, limit = np.array([0.004, 0.006, 0.0]), np.array([4.0, 50.0, 50.0])
    _, w = _draw(paper_cfg, {"actuation": {"lag": tau.tolist(), "delay_steps": d,
                                           "torque_limit": limit.tolist()}})
    plant = Actuator(w)
    e, beta = lag_coefficients(tau, h)
    model = ActuatorModel(e, beta, d, limit)
    seq = np.random.default_rng(5).uniform(-6, 6, (40, 3))
    at_step = []  # the plant's torque at each step's start (before and after its command
    for k in range(40):  # takes over: they differ on a joint without a lag), its mean, c
        before = plant.applied.copy()
        c = plant.command(seq[k])
        start = plant.applied.copy()
        plant.advance(c, h)
        at_step.append((start, c + (start - c) * beta, c, before))
    for k in range(1, 40):
        mean = model.advance(seq[k - 1])
        assert np.allclose(mean, at_step[k - 1][1], atol=1e-12), k
        assert np.allclose(model.applied, at_step[k][3], atol=1e-12), k
        _, ta = model.through_delay()
        if k + d < 40:
            assert np.allclose(ta, at_step[k + d][3], atol=1e-12), k
    assert np.all(np.abs([c for _, _, c, _ in at_step]) <= limit)


def test_a_fallback_nmpc_starts_from_the_torque_already_sent(paper_cfg):
    """An NMPC first called mid-run (the guard's fallback) takes the delay line and the
    joints at the last command sent, not at zero."""
    from exo.sim.protocol import Observation

    cfg = _with_world(paper_cfg, {"actuation": {"lag": 0.005, "delay_steps": 1}})
    case = make_case(cfg, mass=75.0, height=1.75, cycle_time=2.0, trajectory=0,
                     control_step=cfg.simulate.control_step)
    ctl = make_controller("nmpc", cfg, None)
    ctl.reset(case)
    sent = np.array([30.0, -20.0, 10.0])
    obs = Observation.make(1.0, np.array([1.5, 0.2, -0.3]), np.zeros(3), np.zeros(3),
                           np.zeros(3), sent, case.lever_arm, case.body, case.control_step)
    ctl.step(obs)
    assert np.allclose(ctl.actuator.applied, sent)
    assert all(np.allclose(c, sent) for c in ctl.actuator.line)


def test_the_nmpc_that_models_lag_and_delay_tracks_better(paper_cfg):
    """In a world with an 8 ms torque lag and one step of delay, the NMPC that predicts
    with both tracks better than the one that predicts as if there were neither (measured:
    ankle 150 % → 18 % of RMS T_intd on the tall heavy body, the paper's r2)."""
    world = {"actuation": {"lag": 0.008, "delay_steps": 1}}
    err = {}
    for aware in (True, False):
        known = "lag+delay" if aware else "none"
        cfg = _with_world(load_config(REPO / "configs" / "paper.yaml",
                                      [f"nmpc.actuator_model={known}"]), world)
        case = make_case(cfg, mass=140.0, height=2.0, cycle_time=1.75, trajectory=25,
                         control_step=0.002, disturbance=True)
        run = simulate(case, make_controller("nmpc", cfg, None))
        assert run.outcome == "ok"
        s = run.series
        err[aware] = rms(s["T_int"] - s["T_intd"]) / rms(s["T_intd"])
    assert err[True][0] < 0.7 * err[False][0], err


# -- draws -------------------------------------------------------------------------------


def test_world_draws_are_seeded(paper_cfg):
    world = {"seed": 4, "robot": {"mass_factor": {"uniform": [0.8, 1.2]}},
             "sensing": {"torque_noise": 0.5}}
    _, a = _draw(paper_cfg, world, "run 1")
    _, b = _draw(paper_cfg, world, "run 1")
    _, c = _draw(paper_cfg, world, "run 2")
    _, d = _draw(paper_cfg, {**world, "seed": 5}, "run 1")
    assert a.robot == b.robot and a.noise_seed == b.noise_seed
    assert a.robot != c.robot and a.robot != d.robot
    cfg = _with_world(paper_cfg, world)
    runs = []
    for seed in (4, 4, 5):
        cfg = _with_world(paper_cfg, {**world, "seed": seed})
        case = dataclasses.replace(make_case(cfg, mass=75.0, height=1.75, cycle_time=2.0,
                                             trajectory=0, control_step=cfg.simulate.control_step),
                                             duration=0.1)
        runs.append(simulate(case, make_controller("pi", cfg, None)).series["T_int_s"])
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])


def test_keep_total_mass_rescales_the_drawn_segments(paper_cfg):
    case, w = _draw(paper_cfg, {"human": {"mass_factor": [1.0, 1.4, 0.9]}})
    assert sum(w.human.mass) == pytest.approx(sum(case.human.mass), rel=1e-12)
    assert w.human.mass[1] / w.human.mass[0] == pytest.approx(
        1.4 * case.human.mass[1] / case.human.mass[0])


def test_effects_alone_and_the_realistic_config():
    cfg = load_config(REPO / "configs" / "realistic.yaml")
    assert set(active_effects(cfg.world)) == set(EFFECTS) - {"torque limit"}
    for name in active_effects(cfg.world):
        assert active_effects(effect_alone(cfg.world, name)) == [name]


# -- bad input ---------------------------------------------------------------------------


@pytest.mark.parametrize("override, needle", [
    ("world.sensing.torque_noise=-0.1", "world.sensing.torque_noise: must be ≥ 0"),
    ("world.sensing.encoder_bits=7", "world.sensing.encoder_bits"),
    ("world.actuation.lag=-0.001", "world.actuation.lag: must be ≥ 0"),
    ("world.actuation.delay_steps=4", "world.actuation.delay_steps: a delay of 4 steps"),
    ("world.robot.mass_factor=0", "world.robot.mass_factor: must be > 0"),
    ("world.human.com_factor={normal: [1.0, 0.4]}", "world.human.com_factor: must be > 0 for "
                                                    "every draw"),
])
def test_bad_world_gives_one_line_and_writes_nothing(root, override, needle):
    p = run_exo("gen-data", "--config", REPO / "configs" / "realistic.yaml", "--set", override,
                root=root)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], p.stderr
    assert sorted(x.name for x in root.iterdir()) == ["kernels"]


def test_compiled_sensors_equal_the_python_ones(paper_cfg, kernels):
    """The loop's compiled sensors (world_sense) against exo.model.world.Sensors on a random
    path, noise, bias, quantisation, both filters on: the same numbers to rounding."""
    world = {"sensing": {"encoder_bits": 12, "velocity": "difference", "velocity_cutoff_hz": 40.0,
                         "torque_noise": 0.5, "torque_bias": [0.1, -0.2, 0.3],
                         "torque_bandwidth_hz": 150.0},
             "straps": {"lever_arm_factor": 1.1}}
    cfg = _with_world(paper_cfg, world)
    case = dataclasses.replace(make_case(cfg, mass=75.0, height=1.75, cycle_time=2.0,
                                         trajectory=0, disturbance=True,
                                         control_step=cfg.simulate.control_step), duration=0.4)
    rng = np.random.default_rng(9)
    th = np.cumsum(rng.normal(0, 0.003, (case.n_steps, 3)), axis=0) + 1.0
    tint = rng.normal(0, 20, (case.n_steps, 3))
    from exo.sim.simulator import _WorldLoop

    loop = _WorldLoop(case, kernels)
    loop.start(np.concatenate([th[0], np.zeros(3)]), np.concatenate([th[0], np.zeros(3)]))
    py = Sensors(case.world, case.control_step)
    py.reset(th[0], loop.observe.res["T_int"])
    for k in range(case.n_steps):
        xr = np.concatenate([th[k], np.zeros(3)])
        sensed, tintd = loop.sense(k, xr, tint[k])
        want = np.concatenate(py.read(th[k], np.zeros(3), tint[k]))
        assert np.allclose(sensed, want, rtol=0, atol=1e-9), k
        # and T_intd = −G_e of the nominal (Winter) human at the sensed angles (Eqs. 4–7)
        g = np.array(chain_functions().G(want[0:3], case.human.vector())).ravel()
        assert np.allclose(tintd, -g, rtol=0, atol=1e-9), k


def test_noise_of_one_run_does_not_leak_into_the_next(paper_cfg, kernels):
    """The kernels' buffers are shared by the runs of a process: a noiseless world after a
    noisy one reads T_int without noise (and without the last sample as a bias)."""
    from exo.sim.simulator import _WorldLoop

    noisy = _with_world(paper_cfg, {"sensing": {"torque_noise": 2.0}})
    quiet = _with_world(paper_cfg, {"robot": {"mass_factor": 1.1}})
    for cfg in (noisy, quiet):
        case = make_case(cfg, mass=75.0, height=1.75, cycle_time=2.0, trajectory=0,
                         control_step=cfg.simulate.control_step)
        loop = _WorldLoop(case, kernels)
        x = np.concatenate([np.ones(3), np.zeros(3)])
        loop.start(x, x)
        sensed, _ = loop.sense(0, x, np.full(3, 5.0))
    assert np.allclose(sensed[6:9], 5.0, atol=1e-12)


def test_effects_alone_keep_their_settings_and_draws():
    """An effect drawn alone keeps the settings that shape it, and takes the very values
    it takes with every other effect on (each field has its own stream)."""
    cfg = load_config(REPO / "configs" / "realistic.yaml")
    w = cfg.world.model_copy(update={"robot": cfg.world.robot.model_copy(
        update={"friction_velocity": 0.05})})
    alone = effect_alone(w, "joint friction")
    assert alone.robot.friction_velocity == 0.05
    case = make_case(cfg, mass=75.0, height=1.75, cycle_time=2.0, trajectory=0,
                     control_step=cfg.simulate.control_step)
    a = draw_world(w, "run", case.human, case.robot, case.strap)
    b = draw_world(alone, "run", case.human, case.robot, case.strap)
    assert np.array_equal(a.friction, b.friction)
    lag_alone = draw_world(effect_alone(w, "actuator lag"), "run", case.human, case.robot,
                           case.strap)
    assert np.array_equal(lag_alone.lag, a.lag)


def test_evaluate_and_report_in_a_world(pipeline):
    """The smoke model evaluated and reported in a small world through the CLI: the
    population in the world and in the ideal world, each effect alone on one cell, the
    assistance error, and the report's world section with its chart."""
    import json

    root = pipeline["root"]
    world = ["--set", "world.actuation.lag=0.005", "--set", "world.actuation.delay_steps=1",
             "--set", "world.sensing.torque_noise=0.3", "--set", "world.study.heights=[1.45]",
             "--set", "world.study.bmi=[18.0]", "--set", "world.study.cycle_time=1.25"]
    model = ["--model", pipeline["model"]]  # the ideal world's model, evaluated in this one
    p = run_exo("evaluate", "--config", REPO / "configs" / "smoke.yaml", *world, *model,
                root=root)
    assert p.returncode == 0, p.stderr
    folder = max((root / "evaluate").iterdir(), key=lambda f: f.stat().st_mtime)
    m = json.loads((folder / "metrics.json").read_text())
    w = m["world"]
    assert w["effects"] == ["torque sensor", "actuator lag", "loop delay"]
    assert set(w["sensitivity"]["rows"]) == {"ideal world", *w["effects"], "all together"}
    assert w["sensitivity"]["cells"] == 1
    assert len(w["ideal"]["cells"]) == len(m["population"]["cells"])
    # the ideal population is the one the ideal evaluation measured: same numbers
    ideal = json.loads((pipeline["evaluate"] / "metrics.json").read_text())["population"]
    assert w["ideal"]["envelope"] == ideal["envelope"]
    cell = m["population"]["cells"][0]["controllers"]["nmpc"]
    assert cell["mean_relative_assistance_error"] is not None
    p = run_exo("report", "--config", REPO / "configs" / "smoke.yaml", *world, *model, root=root)
    assert p.returncode == 0, p.stderr
    rep = max((root / "report").iterdir(), key=lambda f: f.stat().st_mtime)
    text = (rep / "report.md").read_text()
    assert "## The world as it is" in text and "all together" in text
    assert (rep / "world_sensitivity.png").stat().st_size > 10_000
