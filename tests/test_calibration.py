"""Calibration of the person (exo.model.calibration, `exo calibrate`, `--person`): the regressor
against the chain's own gravity, exact recovery without noise, honest standard errors,
and every bad input in one line."""

import json

import numpy as np
import pytest
from conftest import run_exo

from exo.core.errors import ExoError
from exo.model import calibration as cal
from exo.model.chain import chain_functions, winter_human
from exo.pipeline.load import load_config
from exo.sim.case import configured_case, with_person

PAPER = "configs/paper.yaml"
REALISTIC = "configs/realistic.yaml"
BODY = ["simulate.body.mass=80", "simulate.body.height=1.9"]


def test_regressor_is_the_chains_gravity_and_has_rank_three():
    """G(θ) = Y(θ) p against CasADi's Lagrangian G of the same chain at random angles and
    bodies (both are closed forms of one potential: agreement to rounding, 1e-12 of the
    torque's scale); the three base parameters are all the chain's gravity sees (rank 3)."""
    G = chain_functions().G
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = winter_human(rng.uniform(40, 140), rng.uniform(1.45, 2.0))
        th = rng.uniform([0.8, 0.0, -1.5], [1.7, 2.0, 0.3])
        want = np.asarray(G(th, p.vector())).ravel()
        got = cal.gravity(th, cal.base_params(p))
        assert np.allclose(got, want, rtol=0, atol=1e-12 * np.abs(want).max())
    A = np.vstack([cal.regressor(rng.uniform([0.8, 0, -1.5], [1.7, 2, 0.3])) for _ in range(5)])
    assert np.linalg.matrix_rank(A) == 3


def test_gravity_jacobian_against_finite_differences():
    """∂G/∂θ in closed form against central differences (step 1e-6 rad: truncation
    ~1e-12 of G's curvature, well inside 1e-6 of the entries)."""
    p = cal.base_params(winter_human(80, 1.9))
    th = np.array([1.2, 0.9, -0.6])
    J = cal.gravity_jacobian(th, p)
    h = 1e-6
    fd = np.column_stack([(cal.gravity(th + h * e, p) - cal.gravity(th - h * e, p)) / (2 * h)
                          for e in np.eye(3)])
    assert np.allclose(J, fd, rtol=1e-6, atol=1e-6)


def test_a_calibrated_chain_carries_the_identified_moments():
    p = winter_human(70, 1.75)
    base = cal.base_params(p) * np.array([1.03, 0.97, 1.05])
    q = cal.with_base_params(p, base)
    assert np.allclose(cal.base_params(q), base, rtol=1e-14)
    assert q.mass == p.mass and q.length == p.length and q.inertia == p.inertia


def test_noise_free_calibration_recovers_the_person_exactly():
    """Ideal world, no tone, the passive stiffness exactly its prior's mean: the fit has
    a zero-residual solution at the truth and finds it (1e-6 %; measured ~1e-10 %)."""
    cfg = load_config(PAPER, [*BODY, "calibration.tone=0", "calibration.passive_spread=0"])
    out = cal.calibrate(cfg, configured_case(cfg, cfg.simulate))
    assert np.max(np.abs(out["truth"]["error_pct"])) < 1e-6
    assert np.allclose(out["sensor_gain"], 1.0, atol=1e-8)
    assert np.allclose(out["strap_stiffness"], cfg.straps.stiffness, rtol=1e-6)


def test_the_stated_standard_error_is_the_spread_over_seeds():
    """24 calibrations of one body in the ideal world, each with its own tone and passive
    stiffness (calibration.seed): the base parameters' spread against the mean stated SE.
    The sample SD of 24 draws is within ±30 % of the true one with ~90 % probability, so
    the ratio is held to [0.6, 1.6]."""
    est, se = [], []
    for seed in range(24):
        cfg = load_config(PAPER, [*BODY, f"calibration.seed={seed}"])
        out = cal.calibrate(cfg, configured_case(cfg, cfg.simulate))
        est.append(out["base_params"])
        se.append(out["base_se"])
    ratio = np.std(est, axis=0, ddof=1) / np.mean(se, axis=0)
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio


def test_degenerate_poses_are_refused_in_one_line():
    """Every pose the same: the regressor has rank 3 of the 11 unknowns' columns."""
    th = np.tile([np.pi / 2, 0.0, 0.0], (8, 1))
    with pytest.raises(ExoError, match="do not determine the person"):
        cal.identify(th, np.zeros((8, 3)) + 1.0, np.full(3, 1000.0), True, 4.0)
    with pytest.raises(ExoError, match="too few"):
        cal.identify(th[:3], np.ones((3, 3)), np.full(3, 1000.0), True, 4.0)


def _person_file(tmp_path, cfg_path=REALISTIC, extra=()):
    cfg = load_config(cfg_path, [*BODY, *extra])
    case = configured_case(cfg, cfg.simulate)
    path = tmp_path / "person.json"
    path.write_text(json.dumps(cal.calibrate(cfg, case)))
    return cfg, case, path


def test_a_person_file_is_checked_against_the_run(tmp_path):
    cfg, case, path = _person_file(tmp_path)
    calibrated = with_person(case, str(path))
    assert calibrated.assisted is not None and calibrated.sensor_gain is not None
    assert calibrated.world is case.world  # the plant's person is untouched
    other = configured_case(cfg, cfg.simulate.model_copy(update={"world_tag": "another day"}))
    with pytest.raises(ExoError, match="another draw of the world"):
        with_person(other, str(path))
    heavier = configured_case(cfg, cfg.simulate.model_copy(
        update={"body": cfg.simulate.body.model_copy(update={"mass": 90.0})}))
    with pytest.raises(ExoError, match=r"calibrated for 80 kg / 1\.9 m"):
        with_person(heavier, str(path))
    ideal = load_config(PAPER, BODY)
    with pytest.raises(ExoError, match="needs a world"):
        with_person(configured_case(ideal, ideal.simulate), str(path))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ExoError, match="is not a person file"):
        cal.read_person(bad)
    data = json.loads(path.read_text())
    data["table"]["length"] = [0.4, 0.5, 0.8]
    other_chain = tmp_path / "chain.json"
    other_chain.write_text(json.dumps(data))
    with pytest.raises(ExoError, match="another chain"):
        with_person(case, str(other_chain))
    with pytest.raises(ExoError, match="not found"):
        cal.read_person(tmp_path / "missing.json")


def test_calibrated_target_is_closer_to_the_true_person(tmp_path):
    """The T_intd a calibration gives against the true person's, over the squat's own
    postures, beside the table's, for a person drawn far from the table (64.3 kg / 1.89 m,
    6 s).  Measured: the table 31 / 3.6 / 12 % off (ankle / knee / hip), calibrated
    12 / 1.1 / 0.6 %: closer at every joint, the ankle least (docs/calibration.md: its
    torque is a small difference of large terms)."""
    extra = ["simulate.body.mass=64.3", "simulate.body.height=1.89", "simulate.cycle_time=6",
             "simulate.trajectory=25", "simulate.disturbance=true"]
    cfg = load_config(REALISTIC, extra)
    case = configured_case(cfg, cfg.simulate)
    out = cal.calibrate(cfg, case)
    t = np.linspace(0, case.trajectory.cycle_time, 200)
    th = np.asarray(case.trajectory.evaluate(t)[0])
    true = np.array([cal.gravity(q, cal.base_params(case.world.human)) for q in th])
    lam = case.world.lever_factor[0]  # the calibrated model is in the ankle cuff's units
    fit = np.array([cal.gravity(q, np.asarray(out["base_params"])) for q in th]) * lam
    table = np.array([cal.gravity(q, cal.base_params(case.human)) for q in th])

    def rel(x):
        return np.sqrt(np.mean((x - true) ** 2, axis=0) / np.mean(true**2, axis=0))

    assert rel(table)[0] > 0.1
    assert np.all(rel(fit) < rel(table)), (rel(fit), rel(table))
    assert np.all(rel(fit)[1:] < 0.03), rel(fit)


def test_calibrate_and_simulate_with_the_person_through_the_cli(root, tmp_path):
    case = ["--config", REALISTIC, "--mass", "80", "--height", "1.9", "--cycle-time", "1.25",
            "--trajectory", "25"]
    r = run_exo("calibrate", *case, root=root)
    assert r.returncode == 0, r.stderr
    person = next((root / "calibrate").glob("*/person.json"))
    data = json.loads(person.read_text())
    assert data["manoeuvre_s"] <= 30 and data["compute_s"] < 5
    r = run_exo("simulate", *case, "--controller", "ff", "--person", str(person), root=root)
    assert r.returncode == 0, r.stderr
    bad = tmp_path / "person.json"
    bad.write_text("[]")
    r = run_exo("simulate", *case, "--controller", "ff", "--person", str(bad), root=root)
    assert r.returncode == 2 and "error: --person:" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_the_population_key_holds_the_calibration_only_when_it_calibrates():
    """A population that calibrates its people is keyed by how (the calibration section);
    one that does not is the same artifact whatever that section says."""
    from exo.pipeline.stage_graph import EVALUATE

    def key(*extra):
        return EVALUATE.key(load_config(PAPER, list(extra)))

    assert key() == key("calibration.tone=1")
    on = "evaluation.population.calibrate=true"
    assert key(on) != key()
    assert key(on) != key(on, "calibration.tone=1")
