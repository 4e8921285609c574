"""exo's coupled plant against MuJoCo (exo/sim/crosscheck.py, docs/crosscheck.md).

MuJoCo is the independent oracle: its composite-rigid-body mass matrix, Newton–Euler bias
forces, tendon spring–dampers and RK4 integrator against exo's closed-form chain and its
own RK4 plant step, both fed the MJCF's numbers and nothing of each other's code.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import SMOKE, fresh_root, run_exo

mujoco = pytest.importorskip("mujoco")

from exo.model.chain import Chain, ChainParams  # noqa: E402
from exo.pipeline.load import load_config  # noqa: E402
from exo.sim import crosscheck as xc  # noqa: E402
from exo.sim import mjcf as mj  # noqa: E402
from exo.sim.case import configured_case  # noqa: E402
from exo.sim.h5io import read_group  # noqa: E402

# two squat cycles with the disturbance: 1,500 control steps, so ≥ 1,000 recorded states
# with every one of them checked (every = 1), the 1000 rad/s term included
RUN_SETS = ["simulate.n_cycles=2", "simulate.disturbance=true", "simulate.controller=nmpc"]


@pytest.fixture(scope="module")
def stored_run(tmp_path_factory, kernels):
    """An `exo simulate` artifact of the smoke config (run.h5), made once per module, and
    its case as the run's own recorded config resolves it."""
    from stages import crosscheck as stage
    from stages import simulate as sim

    root = fresh_root(tmp_path_factory.mktemp("crosscheck"))
    cfg = load_config(SMOKE, RUN_SETS)
    folder, _ = sim.run(cfg, root=root)
    run_cfg, robot, alone, _ = stage.read_run(folder)
    case = configured_case(run_cfg, run_cfg.simulate)
    return {"root": root, "folder": folder, "cfg": run_cfg, "case": case, "robot": robot,
            "alone": alone}


@pytest.fixture(scope="module")
def plant(stored_run):
    return xc.MujocoPlant(stored_run["case"])


def test_the_mjcf_read_back_through_mujoco_is_the_configs_plant(stored_run, plant):
    # every number is written as its shortest round-trip repr, so MuJoCo parses the very
    # same double: equal to the last bit, no tolerance
    case = stored_run["case"]
    rb = mj.read_back(plant.model)
    for c, p in (("human", case.human), ("robot", case.robot)):
        np.testing.assert_array_equal(rb.mass[c], p.mass)
        np.testing.assert_array_equal(rb.com[c], p.com)
        np.testing.assert_array_equal(rb.inertia[c], p.inertia)
        np.testing.assert_array_equal(rb.length[c], p.length)
    cfg = stored_run["cfg"]
    np.testing.assert_array_equal(rb.stiffness, cfg.straps.stiffness)
    np.testing.assert_array_equal(rb.damping, cfg.straps.damping)
    np.testing.assert_array_equal(rb.springlength, 0.0)
    np.testing.assert_array_equal(rb.sensing_delay, cfg.human.sensing_delay)
    assert rb.timestep == case.substep
    np.testing.assert_array_equal(rb.gravity, [0.0, 0.0, -9.81])
    assert plant.model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    # the human is Winter's, the robot the config's (SPEC §2–3)
    assert case.human.mass == pytest.approx((2 * 0.0465 * 75, 2 * 0.1 * 75, 0.678 * 75))
    np.testing.assert_array_equal(rb.mass["robot"], cfg.robot.masses)


def test_static_gravity_and_mass_matrix_are_exos_for_both_chains(stored_run, plant):
    # qfrc_bias at zero velocity is MuJoCo's G (Newton–Euler), against exo's G = ∂V/∂θ.
    # Both are sums of a few dozen products of terms ≤ max|G|, each rounding at ~eps
    # (2.2e-16): the bound 1e-12 · max|G| leaves a factor ~100 over that, and a modelling
    # difference (a COM 1 mm off on the 51 kg HAT: 0.5 N·m) is 1e9 times larger
    case = stored_run["case"]
    rng = np.random.default_rng(7)
    poses = np.concatenate([stored_run["robot"]["theta_h"][::50],
                            rng.uniform(case.lower, case.upper, size=(50, 3)),
                            [[np.pi / 2, 0.0, 0.0]]])
    for c, params in (("human", case.human), ("robot", case.robot)):
        chain = Chain(params)
        scale = max(np.max(np.abs(chain.G(q))) for q in poses)
        for q in poses:
            np.testing.assert_allclose(plant.gravity(q, c), chain.G(q), rtol=0, atol=1e-12 * scale)
            M = chain.M(q)
            np.testing.assert_allclose(plant.mass_matrix(q, c), M, rtol=0,
                                       atol=1e-12 * np.max(np.abs(M)))
        # standing upright: no gravity torque (SPEC §1), in MuJoCo too
        np.testing.assert_allclose(plant.gravity([np.pi / 2, 0.0, 0.0], c), 0.0, atol=1e-12 * scale)


def test_one_control_step_from_every_recorded_state_agrees(stored_run, kernels, plant):
    # Both engines take the same classical RK4 steps (MuJoCo's mjINT_RK4 at exo's substep,
    # the brain, the felt torque and d(t) evaluated at every stage) of the same ODE, so the
    # O(h⁵) truncation error per substep is the same in both and cancels: what remains is
    # rounding, ~1e-15 rad.  The bounds, 1e-7 rad and K_s × 1e-7 = 1e-4 N·m, sit eight
    # orders above that and below what a 1 % error in one link's mass makes (next test).
    case, robot = stored_run["case"], stored_run["robot"]
    r = xc.one_step_check(case, robot, kernels, every=1, plant=plant)
    assert r["states"] >= 1000
    assert r["rk4_stages_per_step"] == 4 * case.substeps * case.plant_calls
    assert max(r["theta_h"] + r["theta_r"]) <= 1e-7, r
    assert max(r["T_int"]) <= 1e-4, r
    # the felt torque, recovered from the recorded T_H, restarts exo's own step too: its
    # end state is the run's next row to rounding
    assert max(r["recorded_theta_h"] + r["recorded_theta_r"]) <= 1e-12, r
    assert max(r["recorded_T_int"]) <= 1e-9, r
    # what MuJoCo measures at the start (tendons, the disturbance) is what exo recorded
    assert max(r["start_T_int"]) <= 1e-9 and r["start_d"] <= 1e-12


def test_the_one_step_bound_catches_a_one_percent_mass_error(stored_run, kernels):
    case = stored_run["case"]
    rb = case.robot
    wrong = replace(case, robot=ChainParams((rb.mass[0], 1.01 * rb.mass[1], rb.mass[2]),
                                            rb.length, rb.com, rb.inertia))
    r = xc.one_step_check(case, stored_run["robot"], kernels, every=5, plant=xc.MujocoPlant(wrong))
    assert max(r["theta_r"]) > 1e-7 and max(r["T_int"]) > 1e-4, r


def test_the_command_writes_the_model_and_the_figures(stored_run, tmp_path):
    # the run given (--run), the NMPC's closed loop in MuJoCo on it: the same figures as
    # exo's run to rounding (each engine's rounding, amplified by the closed loop)
    root = stored_run["root"]
    p = run_exo("crosscheck", "--engine", "mujoco", "--run", stored_run["folder"], "--every", "5",
                root=root)
    assert p.returncode == 0, p.stderr
    assert "within tolerance: yes" in p.stdout and "closed loop, nmpc" in p.stdout
    folder = next(f for f in (root / "crosscheck").iterdir() if not f.name.startswith("."))
    xml = (folder / "model.xml").read_text()
    assert 'integrator="RK4"' in xml and '<fixed name="strap_knee"' in xml
    f = json.loads((folder / "crosscheck.json").read_text())
    assert f["within_tolerance"] and f["one_step"]["every"] == 5
    cl = f["closed_loop"]
    assert cl["outcome"] == {"exo": "ok", "mujoco": "ok"}
    assert cl["steps"] == len(stored_run["robot"]["t"])
    assert max(map(abs, cl["difference"]["relative_tracking_error"])) <= 1e-9
    assert max(map(abs, cl["difference"]["human_torque_reduction_pct"])) <= 1e-9
    assert max(cl["series_max_difference"]["theta_r"]) <= 1e-9
    # exo against itself from a start 1e-15 rad away: the NMPC's loop keeps rounding small
    assert cl["within_rounding_floor"]
    assert max(cl["rounding_floor"]["series_max_difference"]["T_int"]) <= 1e-9
    # the model.xml loads as it is in MuJoCo
    m = mujoco.MjModel.from_xml_path(str(folder / "model.xml"))
    assert (m.nq, m.ntendon, m.nu, m.na) == (6, 3, 9, 3)
    # the same command again is a cache hit
    again = run_exo("crosscheck", "--engine", "mujoco", "--run", stored_run["folder"], "--every", "5",
                    root=root)
    assert again.returncode == 0 and "cached:" in again.stdout
    assert read_group(stored_run["folder"] / "run.h5", "robot")["T_R"].shape[1] == 3


def _without_mujoco(tmp_path: Path) -> dict:
    """An environment in which ``import mujoco`` fails, as where it is not installed."""
    fake = tmp_path / "no-mujoco" / "mujoco"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ImportError('No module named mujoco')\n")
    return {"PYTHONPATH": os.pathsep.join([str(fake.parent), *sys.path[1:]])}


def test_without_mujoco_the_command_fails_in_one_line_naming_the_extra(tmp_path):
    p = run_exo("crosscheck", "--engine", "mujoco", "--config", SMOKE, root=fresh_root(tmp_path / "a"),
                env=_without_mujoco(tmp_path))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), p.stderr
    assert "pip install 'exo[mujoco]'" in lines[0]
    assert not (tmp_path / "a" / "simulate").exists()  # before any work


def test_bad_input_is_one_line(tmp_path, stored_run):
    root = fresh_root(tmp_path / "b")
    for args, word in ((("--engine", "bullet"), "--engine"), (("--every", "0"), "--every"),
                       (("--run", tmp_path), "--run"),
                       (("--run", stored_run["folder"], "--mass", "70"), "--run")):
        p = run_exo("crosscheck", "--config", SMOKE, *args, root=root)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and lines[0].startswith(f"error: {word}"), p.stderr


def test_the_library_names_the_extra_when_mujoco_is_missing(monkeypatch):
    from exo.core.errors import ExoError

    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    with pytest.raises(ExoError, match=r"pip install 'exo\[mujoco\]'"):
        mj.require_mujoco()
