"""The C controllers (csrc/policy.c) against their CasADi reference and numpy, and every
controller against the simulator's Controller protocol."""

import numpy as np
import pytest
import torch

from exo.config.registry import make_controller
from exo.hybrid.expert import NmpcController
from exo.hybrid.labels import ExpertLabels
from exo.hybrid.learned import DnnController, GuardedController, HybridController, InputGuard
from exo.hybrid.pi import pi_function, pi_parameters
from exo.net.network import build_mlp
from exo.net.policy import CPiLaw, CPolicy, NumpyPolicy
from exo.nmpc.kernels import InterpretedCall
from exo.pipeline.load import Guard, Hybrid
from exo.sim.protocol import Controller, Observation

LEVER = (0.5, 0.4, 0.4)


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(1)
    net = build_mlp(12, [50, 50, 50], 3)
    state = {k: v.numpy() for k, v in net.state_dict().items()}
    rng = np.random.default_rng(0)
    lo = rng.uniform(-60, -1, 12)
    meta = {"input_scaler": {"lo": lo.tolist(), "hi": (lo + rng.uniform(2, 120, 12)).tolist()},
            "output_scaler": {"lo": [-150.0, -80, -120], "hi": [40.0, 200, 90]}}
    return NumpyPolicy(state, meta)


def _observations(n, seed=2):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        tint, tintd = rng.normal(0, 40, 3), rng.normal(0, 40, 3)
        yield Observation.make(0.0, rng.normal(1, 0.5, 3), rng.normal(0, 1, 3), tint, tintd,
                               rng.normal(0, 50, 3), LEVER)


def test_c_policy_matches_numpy(policy):
    """Same float64 arithmetic in another order, tanh via exp: 1e-10 N·m on ~100 N·m."""
    c = CPolicy(policy)
    for obs in _observations(50):
        x = np.concatenate([obs.theta, obs.dtheta, obs.tint, obs.tintd])
        c.x[:] = x
        c()
        np.testing.assert_allclose(c.y, policy(x), atol=1e-10)


@pytest.mark.parametrize("gains", [Hybrid(), Hybrid(output_limit=30.0),
                                   Hybrid(output_limit=30.0, anti_windup=True, integral_limit=12.0)])
def test_c_hybrid_matches_casadi_reference(policy, gains):
    """The network sums its dot products in another order in C and tanh goes through exp:
    ~1e-13 N·m on ~100 N·m torques, so 1e-9; the PI part adds no error of its own (it is
    the reference's operations, see the bit-for-bit test below)."""
    fast = HybridController(policy, "paper", gains, LEVER, compiled=True)
    ref = HybridController(policy, "paper", gains, LEVER, compiled=False)
    assert fast.compiled and not ref.compiled
    fast.reset(None)
    ref.reset(None)
    for obs in _observations(300):
        np.testing.assert_allclose(fast.step(obs), ref.step(obs), atol=1e-9)
        for a, b in zip(fast.last_parts, ref.last_parts, strict=True):
            np.testing.assert_allclose(a, b, atol=1e-9)
    np.testing.assert_allclose(fast.integral_sum, ref.integral_sum, rtol=1e-12)


def test_dnn_controller_paths_agree(policy):
    """The network in C and in CasADi, summed in different orders: 1e-9 N·m as above."""
    fast, ref = DnnController(policy, "paper"), DnnController(policy, "paper", compiled=False)
    for obs in _observations(20):
        np.testing.assert_allclose(fast.step(obs), ref.step(obs), atol=1e-9)


PI_GAINS = Hybrid(kp=0.2, ki=0.13, anti_windup=True, integral_limit=12.0, output_limit=30.0,
                  rate_limit=2.0)
"""Every option of the PI law on, with limits the random inputs below reach often."""


def test_c_pi_step_is_the_casadi_pi_law_bit_for_bit():
    """policy.c's exo_pi_step (the hybrid's and the PI baselines' PI) against the CasADi
    reference :func:`pi_law`, with anti-windup, the integral clamp, saturation and the move
    bound all active on many steps.  Exact equality: the C does the reference's IEEE
    double operations in the same order (built with -std=c99, so GCC contracts no
    multiply-add into an FMA), hence any difference is a different law."""
    par = pi_parameters(PI_GAINS, LEVER)
    c = CPiLaw(par, bound_moves=True)
    ref = InterpretedCall(pi_function())
    ref.arg["par"][:] = par
    prev = np.zeros(3)
    rng = np.random.default_rng(4)
    held = clamped = saturated = bounded = 0
    for k in range(2000):
        # stretches of a steady push (windup, saturation) between random steps
        push = rng.normal(0, 20, 3) if k % 200 < 100 else 0.0
        O, tint, tintd = rng.normal(0, 15, 3), rng.normal(0, 20, 3) + push, rng.normal(0, 20, 3)
        s_before = ref.arg["s"].copy()
        c.O[:], c.tint[:], c.tintd[:] = O, tint, tintd
        ref.arg["O"][:], ref.arg["tint"][:], ref.arg["tintd"][:] = O, tint, tintd
        c()
        ref()
        rate = PI_GAINS.rate_limit
        want_T = np.minimum(np.maximum(ref.res["T_R"], prev - rate), prev + rate)
        np.testing.assert_array_equal(c.views["T_R"], want_T)
        np.testing.assert_array_equal(c.views["O"], O)
        np.testing.assert_array_equal(c.views["P"], ref.res["P"])
        np.testing.assert_array_equal(c.views["I"], ref.res["I"])
        np.testing.assert_array_equal(c.s, ref.res["s_next"])
        np.testing.assert_array_equal(c.prev, want_T)
        e = (tint - tintd) / np.asarray(LEVER)
        unsat = O + PI_GAINS.kp * e + PI_GAINS.ki * (s_before + e)
        held += int(np.sum((np.abs(unsat) > PI_GAINS.output_limit) & (e * unsat > 0)))
        clamped += int(np.sum(np.abs(ref.res["I"]) == PI_GAINS.integral_limit))
        saturated += int(np.sum(np.abs(ref.res["T_R"]) == PI_GAINS.output_limit))
        bounded += int(np.sum(want_T != ref.res["T_R"]))
        ref.arg["s"][:] = ref.res["s_next"]
        prev = want_T
    # of 6000 joint-steps each case occurs on 1000-5700 (seed 4); 100 proves it was exercised
    assert min(held, clamped, saturated, bounded) > 100, (held, clamped, saturated, bounded)


def test_every_controller_has_the_protocols_members(paper_cfg, kernels, policy):
    """What the simulator and the wrappers use (:class:`exo.sim.protocol.Controller`) is there
    on every controller, so that none of them is probed for it."""
    members = [*Controller.__annotations__, *(k for k, v in vars(Controller).items()
                                              if callable(v) and not k.startswith("_"))]
    assert {"kernels", "set_applied", "run_meta", "reset", "step"} <= set(members)
    made = [make_controller(n, paper_cfg, kernels) for n in ("nmpc", "nmpc+pi", "pi")]
    made += [DnnController(policy, "paper"), HybridController(policy, "paper", Hybrid(), LEVER)]
    made += [GuardedController(made[-1], InputGuard(Guard(enabled=True), policy), None),
             ExpertLabels(made[3], NmpcController.from_config(paper_cfg, kernels))]
    for ctl in made:
        missing = [m for m in members if not hasattr(ctl, m)]
        assert not missing, (ctl.name, missing)
        assert ctl.run_meta() == ({"guard_fires": 0} if isinstance(ctl, GuardedController) else {})


def _held_configs(obj, seen=None, depth=0) -> list[str]:
    """Where ``obj``'s attributes (and theirs, through wrapped controllers, lists, dicts)
    hold a whole config: the attribute paths."""
    from exo.config.schema import ExoConfig

    seen = set() if seen is None else seen
    if id(obj) in seen or depth > 6:
        return []
    seen.add(id(obj))
    if isinstance(obj, ExoConfig):
        return [""]
    if isinstance(obj, dict):
        items = obj.items()
    elif isinstance(obj, list | tuple):
        items = enumerate(obj)
    elif hasattr(obj, "__dict__") and type(obj).__module__.startswith("exo."):
        items = vars(obj).items()
    else:
        return []
    return [f".{k}{p}" for k, v in items for p in _held_configs(v, seen, depth + 1)]


def test_no_controller_holds_the_whole_config(paper_cfg, kernels, policy):
    """Every registered controller is built from resolved, typed inputs (its sections, the
    NMPC's :class:`~exo.nmpc.problem.NmpcSpec`): the config stops at its build function.
    Checked on each one built by name (the learned ones behind the guard, with the NMPC
    fallback) and reset for a case."""
    from exo.config import registry
    from exo.sim.case import make_case

    cfg = paper_cfg.model_copy(update={"guard": Guard(enabled=True, fallback="nmpc")})
    case = make_case(cfg, mass=70, height=1.75, cycle_time=3.0, trajectory=0,
                     control_step=0.002)
    for name in registry.names():
        ctl = make_controller(name, cfg, kernels, policy, "paper")
        ctl.reset(case)
        assert _held_configs(ctl) == [], (name, _held_configs(ctl))
    # the check sees one
    class Planted:
        def __init__(self):
            self.inner = [{"cfg": cfg}]
    Planted.__module__ = "exo.planted"
    assert _held_configs(Planted()) == [".inner.0.cfg"]
