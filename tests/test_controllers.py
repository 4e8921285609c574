"""The C controllers (csrc/policy.c) against their CasADi reference and numpy."""

import numpy as np
import pytest
import torch

from exo.config import Hybrid
from exo.controllers import DnnController, HybridController
from exo.network import build_mlp
from exo.policy import CPolicy, NumpyPolicy
from exo.simulator import Observation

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
    fast, ref = DnnController(policy, "paper"), DnnController(policy, "paper", compiled=False)
    for obs in _observations(20):
        np.testing.assert_allclose(fast.step(obs), ref.step(obs), atol=1e-9)
