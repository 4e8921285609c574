"""The closed loop in C (csrc/loop.c) against the Python loop it replaces (the reference,
exo.sim.simulator._python_steps): the same series bit for bit for every controller, the same
divergence, the same world.

Only exact equality is a real check: both engines do the same double operations in the
same order, and the closed loop amplifies a last-bit difference into visible torque within
a second (a move bound rounded differently moved NMPC + PI's T_R by 4.5 N·m once), so any
tolerance would hide the very bug these tests look for."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import REPO

from exo.config.registry import make_controller
from exo.hybrid.expert import NmpcController
from exo.hybrid.labels import ExpertLabels
from exo.hybrid.learned import GuardedController, InputGuard
from exo.net.network import build_mlp
from exo.net.policy import NumpyPolicy
from exo.nmpc.kernels import load_kernels
from exo.pipeline.load import Guard, load_config
from exo.sim.case import make_case
from exo.sim.simulator import simulate

TIMES = ("solver_time", "step_time")


def _case(cfg, **kw):
    kw.setdefault("control_step", cfg.simulate.control_step)
    case = make_case(cfg, mass=80, height=1.90, cycle_time=1.5, trajectory=25, disturbance=True,
                     **kw)
    # an initial offset (the robot starts away from the human) and one second of squat
    return dataclasses.replace(case, duration=1.0, robot_offset=np.radians([3.0, -2.0, 1.5]))


def _policy(cfg, kernels, out_range: float) -> NumpyPolicy:
    """A random tanh network whose input scaler spans the middle of an NMPC run's inputs
    (so a range guard fires on part of the run) and whose outputs span ±out_range N·m."""
    run = simulate(_case(cfg), NmpcController.from_config(cfg, kernels), kernels, engine="python")
    s = run.series
    x = np.hstack([s["theta_r"], s["dtheta_r"], s["T_int"], s["T_intd"]])
    lo, hi = np.percentile(x, 5, axis=0), np.percentile(x, 95, axis=0)
    torch.manual_seed(3)
    net = build_mlp(12, [16, 16], 3)
    state = {k: v.detach().numpy() for k, v in net.state_dict().items()}
    meta = {"input_scaler": {"lo": lo.tolist(), "hi": hi.tolist()},
            "output_scaler": {"lo": [-out_range] * 3, "hi": [out_range] * 3},
            "input_set": "paper",
            "input_envelope": {"lo": lo.tolist(), "hi": hi.tolist()}}
    return NumpyPolicy(state, meta)


def _assert_same(fast, ref):
    assert (fast.outcome, fast.reason, fast.n_steps) == (ref.outcome, ref.reason, ref.n_steps)
    assert fast.series.keys() == ref.series.keys()
    for key, val in ref.series.items():
        if key not in TIMES:
            np.testing.assert_array_equal(fast.series[key], val, err_msg=key)
    assert fast.meta == ref.meta


def _both(case, make, kernels):
    """The compiled and the Python run of ``case``, each with a fresh controller."""
    c1, c2 = make(), make()
    return simulate(case, c1, kernels, engine="compiled"), simulate(case, c2, kernels,
                                                                     engine="python"), c1, c2


def _guarded(cfg, kernels, policy, name, fallback: str):
    inner = make_controller(name, cfg.model_copy(update={"guard": Guard()}), kernels, policy)
    guard = InputGuard(Guard(enabled=True, kind="range", margin=0.0), policy, inner.cpolicy)
    fb = NmpcController.from_config(cfg, kernels) if fallback == "nmpc" else None
    return GuardedController(inner, guard, fb)


CONTROLLERS = ["nmpc", "nmpc+pi", "pi", "nmpc-dnn", "hybrid", "guarded hybrid, nmpc fallback",
               "guarded nmpc-dnn, held", "labels"]


@pytest.mark.parametrize("which", CONTROLLERS)
def test_every_controller_gives_the_python_loops_run(paper_cfg, kernels, which):
    """One case with the paper's disturbance and an initial offset: every series (state,
    torques, T_R's split, solver status and iterations, labels) to the last bit."""
    policy = _policy(paper_cfg, kernels, out_range=3.0)
    if which.startswith("guarded"):
        name = which.split()[1].rstrip(",")
        fallback = "nmpc" if which.endswith("nmpc fallback") else "hold"

        def make():
            return _guarded(paper_cfg, kernels, policy, name, fallback)
    elif which == "labels":
        def make():
            learner = make_controller("hybrid", paper_cfg, kernels, policy)
            return ExpertLabels(learner, NmpcController.from_config(paper_cfg, kernels))
    else:
        def make():
            return make_controller(which, paper_cfg, kernels, policy)
    case = _case(paper_cfg)
    fast, ref, c_fast, c_ref = _both(case, make, kernels)
    assert ref.outcome == "ok" and ref.n_steps == case.n_steps
    _assert_same(fast, ref)
    if which == "labels":
        np.testing.assert_array_equal(c_fast.labels, c_ref.labels)
        assert np.isfinite(c_ref.labels).all()
    if which.startswith("guarded"):
        # the guard fired on part of the run only, so both branches were taken
        assert 0 < c_ref.fired < case.n_steps and c_fast.fired == c_ref.fired, c_ref.fired


def test_a_diverging_run_stops_at_the_same_step_for_the_same_reason(paper_cfg, kernels):
    """A network with outputs of ±3000 N·m walks the robot out of its joint limits (at
    its move bound of 5 N·m per step): both loops stop at the same step, same reason."""
    policy = _policy(paper_cfg, kernels, out_range=3000.0)
    case = _case(paper_cfg)
    fast, ref, _, _ = _both(case, lambda: make_controller("nmpc-dnn", paper_cfg, kernels, policy),
                            kernels)
    assert ref.outcome == "diverged" and ref.n_steps < case.n_steps
    assert "outside" in ref.reason
    _assert_same(fast, ref)


@pytest.fixture(scope="module")
def world_cfg():
    """configs/realistic.yaml with an NMPC that does not model the actuator (the one kind
    whose delay line stays in Python)."""
    cfg = load_config(REPO / "configs" / "realistic.yaml")
    return cfg.model_copy(update={"nmpc": cfg.nmpc.model_copy(update={"actuator_model": "none"})})


@pytest.mark.parametrize("name", ["nmpc", "nmpc+pi", "pi", "hybrid"])
def test_the_world_gives_the_python_loops_run(world_cfg, name):
    """The realistic world (sensor noise, quantised encoders, filtered velocity, a lagged
    and delayed actuator with a torque limit, model error): the same run to the last bit."""
    n = world_cfg.nmpc
    kernels = load_kernels(world_cfg.simulation.substeps, n.prediction_horizon, n.control_horizon,
                           "compiled")
    policy = _policy(world_cfg, kernels, out_range=3.0)
    case = _case(world_cfg)
    assert case.world is not None and case.world.delay_steps > 0
    fast, ref, _, _ = _both(case, lambda: make_controller(name, world_cfg, kernels, policy),
                            kernels)
    assert ref.outcome == "ok"
    _assert_same(fast, ref)


@pytest.mark.parametrize("known", ["delay", "lag+delay"])
@pytest.mark.parametrize("name", ["nmpc", "nmpc+pi"])
def test_an_actuator_aware_nmpc_gives_the_python_loops_run(kernels, known, name):
    """The NMPC that models the actuator (``nmpc.actuator_model``: its delay line, the
    lag, the state carried over the delay) in the realistic world: the same run."""
    cfg = load_config(REPO / "configs" / "realistic.yaml")
    cfg = cfg.model_copy(update={"nmpc": cfg.nmpc.model_copy(update={"actuator_model": known})})
    case = _case(cfg)
    fast, ref, c_fast, _ = _both(case, lambda: make_controller(name, cfg, kernels), kernels)
    assert ref.outcome == "ok"
    _assert_same(fast, ref)
    nmpc = c_fast if name == "nmpc" else c_fast.base
    assert nmpc.actuator is not None and nmpc.actuator.delay == case.world.delay_steps > 0


def test_a_controller_without_a_c_twin_runs_in_python(paper_cfg, kernels):
    """``auto`` runs a controller the C loop does not know in Python; ``compiled`` says so."""

    class Zero:
        name, kernels, last_solve, last_parts = "zero", None, None, None

        def reset(self, case):
            pass

        def step(self, obs):
            return np.zeros(3)

        def set_applied(self, u):
            pass

        def run_meta(self):
            return {}

    case = dataclasses.replace(_case(paper_cfg), duration=0.1)
    with pytest.raises(ValueError, match="no compiled loop"):
        simulate(case, Zero(), kernels, engine="compiled")
    _assert_same(simulate(case, Zero(), kernels), simulate(case, Zero(), kernels, engine="python"))


def test_an_nmpc_of_other_horizons_than_the_loops_library_runs_in_python(paper_cfg, kernels):
    """The loop calls its own library's solver (built for its horizons); an NMPC whose
    kernels are another library (here P = M = 3 in a loop built for P = M = 2) runs in
    Python under ``auto`` and is refused under ``compiled`` (a review found the C loop
    solving it with the wrong horizons: 2 N·m off and a write past its moves)."""
    n = paper_cfg.simulation
    other = load_kernels(n.substeps, 2, 2, "compiled")
    case = dataclasses.replace(_case(paper_cfg), duration=0.1)
    with pytest.raises(ValueError, match="no compiled loop"):
        simulate(case, NmpcController.from_config(paper_cfg, kernels), other, engine="compiled")
    _assert_same(simulate(case, NmpcController.from_config(paper_cfg, kernels), other),
                 simulate(case, NmpcController.from_config(paper_cfg, kernels), kernels, engine="python"))


def test_this_machines_vector_instructions_change_no_bit(paper_cfg, kernels, monkeypatch):
    """The loop's library is built with ``-march=native -mno-fma`` (when the compiler
    takes them) beside ``-std=c99 -ffp-contract=off``: no fused multiply-add, no
    reassociation, so the runs are those of the plain build to the last bit (NMPC, whose
    residual and Jacobian the vector instructions speed up most, and NMPC + PI), and the
    library holds no fused instruction (GCC's vectoriser emitted one under -march=native
    alone, in the reference table's code: a last-bit change the table test caught)."""
    from exo.native import cbuild
    from exo.nmpc import kernels as K

    if cbuild.native_target(cbuild.find_compiler()) is None:
        pytest.skip("the compiler takes no -march=native here")
    case = _case(paper_cfg)
    native = {name: simulate(case, make_controller(name, paper_cfg, kernels), kernels)
              for name in ("nmpc", "nmpc+pi")}
    monkeypatch.setenv("EXO_NATIVE", "0")
    cbuild.native_target.cache_clear()
    try:
        n = paper_cfg.nmpc
        plain_k = K.load_kernels.__wrapped__(paper_cfg.simulation.substeps, n.prediction_horizon,
                                             n.control_horizon, "compiled")
        assert plain_k.library != kernels.library  # another library, built without it
        assert cbuild.fused_ops(Path(kernels.library)) in (0, None)
        for name, run in native.items():
            _assert_same(simulate(case, make_controller(name, paper_cfg, plain_k), plain_k), run)
    finally:
        monkeypatch.delenv("EXO_NATIVE")
        cbuild.native_target.cache_clear()


@pytest.mark.parametrize("control_step, cycle_time, trajectory", [
    (0.002, 1.75, 25), (0.004, 1.25, 3), (0.008, 6.0, 26), (0.002, 3.0, 0)])
def test_the_reference_table_in_c_is_numpys(paper_cfg, kernels, control_step, cycle_time,
                                            trajectory):
    """The loop library's reference table (every RK4 stage time of every plant call, over
    two cycles: standing, descent, hold and ascent) equals exo.motion.trajectories' numpy code,
    its reference, to the last bit."""
    from exo.sim.simulator import _reference_table

    case = make_case(paper_cfg, mass=70, height=1.75, cycle_time=cycle_time,
                     trajectory=trajectory, control_step=control_step, n_cycles=2)
    fast, ref = _reference_table(case, kernels), _reference_table(case)
    assert fast.shape == ref.shape == (case.n_steps, case.plant_calls, 9 * (2 * case.substeps + 1))
    np.testing.assert_array_equal(fast, ref)


def test_the_bench_judges_each_speed_goal_from_its_own_figures():
    """The goals table of ``exo bench`` reads the compiled loop's medians and gen-data's
    all-worker rate per worker: each goal flips exactly where its bound is crossed."""
    from stages.bench import speed_goals

    def figures(nmpc, nmpc_pi, pi, dnn, hybrid, rate):
        steps = {"nmpc": nmpc, "nmpc+pi": nmpc_pi, "pi": pi, "nmpc-dnn": dnn, "hybrid": hybrid}
        return {"loop": {"kernels": "compiled",
                         "controllers": {c: {"compiled": {"step_us": v}} for c, v in steps.items()}},
                "gen_data": {"all_workers": {"samples_per_s": rate, "workers": 2}, "scaling": 1.9}}

    assert [met for *_, met in speed_goals(figures(30.0, 32.0, 2.0, 2.0, 2.0, 40_000))] == [True] * 5
    assert [met for *_, met in speed_goals(figures(30.1, 32.2, 2.1, 2.11, 2.0, 39_999))] == [False] * 5
    # gen-data is judged per worker: 2 workers at 40,000 samples/s pass, 4 at 40,000 do not
    many = figures(30.0, 32.0, 2.0, 2.0, 2.0, 40_000)
    many["gen_data"]["all_workers"]["workers"] = 4
    assert speed_goals(many)[-1][2] is False
    assert speed_goals({}) == []


def test_the_loops_structs_are_laid_out_alike_in_c_and_ctypes(kernels):
    """One description (exo.native.layout.LOOP_STRUCTS) gives the C typedefs and the ctypes twins;
    the compiled library's offsetof/sizeof of every field and struct equal the twins'."""
    import ctypes

    from exo.native.layout import LOOP_STRUCTS, check_struct_layout, loop_ctypes

    fn = kernels.lib.exo_struct_layout
    fn.argtypes, fn.restype = [ctypes.POINTER(ctypes.c_longlong), ctypes.c_int], ctypes.c_int
    twins = loop_ctypes()
    check_struct_layout(fn, twins)  # raises on the first difference
    n = sum(len(s.fields) for s in LOOP_STRUCTS) + len(LOOP_STRUCTS)
    out = (ctypes.c_longlong * n)()
    assert fn(out, n) == n and out[-1] == ctypes.sizeof(twins["exo_loop"])


def test_a_struct_that_differs_from_the_library_is_named():
    """The check is not vacuous: a library reporting one field 8 bytes further (another
    build, another ABI) is refused with that field's name."""
    import ctypes

    from exo.native.layout import CTL, LOOP_STRUCTS, check_struct_layout, loop_ctypes

    twins = loop_ctypes()
    truth = [getattr(twins[s.name], f).offset for s in LOOP_STRUCTS for _, f, _ in s.fields]
    truth += [ctypes.sizeof(twins[s.name]) for s in LOOP_STRUCTS]
    shifted = list(truth)
    i = sum(len(s.fields) for s in LOOP_STRUCTS[:1]) + [f for _, f, _ in CTL.fields].index("rate")
    shifted[i] += 8

    def report(out, n):
        for j, v in enumerate(shifted[:n]):
            out[j] = v
        return len(shifted)

    with pytest.raises(RuntimeError, match=r"exo_ctl\.rate: \d+ bytes in the loop's library"):
        check_struct_layout(report, twins)
