"""Population sampling, DAgger rounds, the input sets with body and step, the runtime guard."""

import dataclasses
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import SMOKE, fresh_root, run_exo

from exo.pipeline.load import apply_overrides, load_config, resolved_dict, validate

ROUND = ["dagger.rounds=1", "dagger.sampling.runs=2", "dagger.sampling.cycle_times=[1.0,1.2]",
         "dagger.epochs=3"]


def _cfg(*overrides):
    return load_config(SMOKE, list(overrides))


def test_sampled_plan_is_a_seeded_latin_hypercube_within_the_ranges():
    from exo.data.plan import plan

    cfg = _cfg("dataset.sampling.runs=200", "dataset.sampling.disturbance_share=0.5")
    specs = plan(cfg)
    assert plan(cfg) == specs  # seeded: the same plan again
    assert plan(_cfg("dataset.sampling.runs=200", "dataset.sampling.seed=1")) != specs
    sa = cfg.dataset.sampling
    h = np.array([s.height for s in specs])
    bmi = np.array([s.mass / s.height**2 for s in specs])
    tc = np.array([s.cycle_time for s in specs])
    assert sa.heights[0] <= h.min() and h.max() <= sa.heights[1]
    assert sa.cycle_times[0] <= tc.min() and tc.max() <= sa.cycle_times[1]
    # mass is rounded to 0.1 kg: BMI within the range up to that rounding
    assert sa.bmi[0] - 0.05 / 1.4**2 <= bmi.min() and bmi.max() <= sa.bmi[1] + 0.05 / 1.4**2
    # Latin hypercube: one point in each of the 200 height strata of 2.75 mm; rounding to
    # 0.1 mm moves a point across an edge with chance ~0.04, so allow 8 misses (200
    # independent uniform draws would fill only ~126 strata)
    strata = np.floor((h - sa.heights[0]) / (sa.heights[1] - sa.heights[0]) * 200)
    assert len(np.unique(strata)) >= 192
    on = np.array([s.disturbance_scale > 0 for s in specs])
    # binomial(200, 0.5): 5 standard deviations is ±35
    assert abs(on.sum() - 100) <= 35
    assert all(s.disturbance_phase == 0 for s in specs if s.disturbance_scale == 0)
    assert {s.control_step for s in specs} == set(cfg.dataset.control_steps)
    # log-spaced cycle times: half the runs below the range's geometric mean (a Latin
    # hypercube: exactly, up to rounding), against 27 % of uniformly spaced ones
    log = plan(_cfg("dataset.sampling.runs=200", "dataset.sampling.cycle_time_scale=log"))
    gm = np.sqrt(sa.cycle_times[0] * sa.cycle_times[1])
    assert abs(np.mean([s.cycle_time < gm for s in log]) - 0.5) <= 0.01
    assert abs(np.mean(tc < gm) - (gm - sa.cycle_times[0]) / np.ptp(sa.cycle_times)) <= 0.01


def test_a_sampled_rollout_runs_its_disturbance_and_offset(smoke_cfg):
    """The case of a planned run carries its own amplitude factor and phase."""
    from exo.data.plan import RunSpec
    from exo.learn.rollouts import run_case

    cfg = _cfg("dataset.initial_offset_deg=2")
    spec = RunSpec(0, 0, 70.0, 1.7, 1.0, 0.002, 5, 500, 2.0, 1.0)
    case = run_case(cfg, spec)
    terms = cfg.disturbance.terms
    assert case.dist[0] == pytest.approx(2.0 * terms[0].amplitude)
    assert case.dist[2] == pytest.approx(terms[0].phase + 1.0)
    assert 0 < np.abs(np.degrees(case.robot_offset)).max() <= 2.0
    off = run_case(cfg, dataclasses.replace(spec, disturbance_scale=0.0))
    assert not off.dist.any()


@pytest.fixture(scope="module")
def dagger_round(pipeline, tmp_path_factory):
    """One DAgger round on the smoke pipeline's data and model, in a fresh root."""
    from stages import dagger

    root = fresh_root(tmp_path_factory.mktemp("dagger"))
    cfg = _cfg(*ROUND)
    folder, manifest = dagger.run(cfg, dataset=pipeline["dataset"], model=pipeline["model"],
                                  workers=1, root=root)
    return {"cfg": cfg, "root": root, "folder": folder, "manifest": manifest,
            "summary": dagger.read_summary(folder), "pipeline": pipeline}


def test_a_dagger_round_adds_exactly_the_visited_states_labelled_by_the_expert(dagger_round):
    from exo.config.registry import make_controller
    from exo.data.plan import sample_plan
    from exo.net.policy import load_policy
    from exo.nmpc.kernels import load_kernels
    from exo.nmpc.problem import NmpcProblem
    from exo.nmpc.solver import GaussNewtonSolver
    from exo.sim.simulator import simulate

    cfg, pipe = dagger_round["cfg"], dagger_round["pipeline"]
    r1 = dagger_round["summary"]["rounds"][1]
    specs = sample_plan(cfg, cfg.dagger.sampling, cfg.dagger.sampling.seed + 1)
    policy, _ = load_policy(pipe["model"], cfg)
    n = cfg.nmpc
    kernels = load_kernels(cfg.simulation.substeps, n.prediction_horizon, n.control_horizon)
    with h5py.File(r1["dataset"]) as f:
        assert f.attrs["driver"] == "hybrid (labelled by nmpc)"
        s = {k: f["samples"][k][()] for k in f["samples"]}
        starts, counts = f["runs/start"][()], f["runs/n_samples"][()]
    assert len(s["t"]) == sum(counts) == r1["samples"]
    from exo.learn.rollouts import run_case

    checked = 0
    for spec, start, count in zip(specs, starts, counts, strict=True):
        case = run_case(cfg, spec)
        # the learner alone, as it drove: the same states, step by step
        run = simulate(case, make_controller("hybrid", cfg, kernels, policy), kernels)
        assert run.n_steps == count
        rows = slice(start, start + count)
        for name in ("theta_r", "dtheta_r", "T_int", "T_intd"):
            np.testing.assert_array_equal(s[name][rows], run.series[name].astype(np.float32))
        applied = run.series["T_R"]
        np.testing.assert_array_equal(s["T_R_prev"][rows][1:], applied[:-1].astype(np.float32))
        # the labels are the expert's answers there, not what was applied
        assert np.abs(s["T_R"][rows] - applied).max() > 1e-3
        # the expert's solver walked along the learner's states, as the labeller ran it: its
        # warm start and (offset-free NMPC) its disturbance estimate learn from the torque
        # the learner applied
        problem = NmpcProblem.from_config(cfg, case.robot, case.control_step)
        solver = GaussNewtonSolver(problem, kernels)
        sr = run.series
        labels = np.zeros((count, 3))
        for k in range(count):
            x = np.concatenate([sr["theta_r"][k], sr["dtheta_r"][k]])
            prev = applied[k - 1] if k else np.zeros(3)
            labels[k] = solver.solve(x, prev, sr["T_int"][k], sr["T_intd"][k], k > 0).u
        # float32 storage of ~10–100 N·m labels: 1e-5 relative
        np.testing.assert_allclose(s["T_R"][rows], labels, rtol=1e-5, atol=1e-4)
        checked += 1
    assert checked == 2


def test_a_dagger_rerun_is_a_cache_hit_and_trains_on_all_the_data(dagger_round):
    from stages import dagger

    again, manifest = dagger.run(dagger_round["cfg"], dataset=dagger_round["pipeline"]["dataset"],
                                 model=dagger_round["pipeline"]["model"], workers=1,
                                 root=dagger_round["root"])
    assert manifest["cached"] and again == dagger_round["folder"]
    r1 = dagger_round["summary"]["rounds"][1]
    train_manifest = json.loads((dagger_round["root"] / "train" / r1["model"].split("/")[-1]
                                 / "manifest.json").read_text())
    with h5py.File(dagger_round["pipeline"]["dataset"]) as f:
        base = len(f["samples/t"])
    # both datasets, minus the 10 % validation runs and the failed solves
    total = train_manifest["train_samples"] + train_manifest["val_samples"]
    assert base < total <= base + r1["samples"]
    assert train_manifest["upstream"]["init"] == dagger_round["summary"]["rounds"][0]["model_hash"]


def test_dagger_through_the_cli_locates_the_last_round(dagger_round):
    """``exo dagger`` then ``exo evaluate`` on the same config picks the last round's model."""
    from exo.pipeline.keys import model_folder

    root = dagger_round["root"]
    pipe = dagger_round["pipeline"]
    # the round-0 artifacts where locate looks for them
    for stage, src in (("gen-data", pipe["dataset"].parent), ("train", pipe["model"])):
        dst = root / stage / src.name
        dst.parent.mkdir(exist_ok=True)
        if not dst.exists():
            dst.symlink_to(src)
    p = run_exo("dagger", "--config", SMOKE, *[a for o in ROUND for a in ("--set", o)],
                "--workers", "1", root=root)
    assert p.returncode == 0, p.stderr
    assert "cached" in p.stdout
    cfg = _cfg(*ROUND)
    last = model_folder(cfg, root)
    assert str(last) == dagger_round["summary"]["rounds"][-1]["model"]
    rounds = dagger_round["summary"]["rounds"]
    assert [r["round"] for r in rounds] == [0, 1] and all("envelope" in r for r in rounds)
    sets = [a for o in ROUND for a in ("--set", o)]
    for stage in ("evaluate", "report"):
        p = run_exo(stage, "--config", SMOKE, *sets, root=root)
        assert p.returncode == 0, (stage, p.stderr)
    assert "population goals" in p.stdout
    report = next(f for f in (root / "report").iterdir() if not f.name.startswith("."))
    md = (report / "report.md").read_text()
    assert "## DAgger (hybrid drives, the NMPC labels)" in md
    assert "Population goals" in md and (report / "dagger_rounds.png").stat().st_size > 10_000
    p = run_exo("dagger", "--config", SMOKE, root=root)  # dagger.rounds = 0 in smoke.yaml
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "dagger.rounds" in p.stderr


# -- input sets --------------------------------------------------------------------------


def test_body_and_step_inputs_come_from_the_run_and_the_model_refuses_the_paper_set(pipeline, root):
    from exo.core.errors import ExoError
    from exo.data.dataset import load_arrays
    from exo.net.network import column_names, observation_index
    from exo.net.policy import load_policy
    from stages import train

    cfg = _cfg("dnn.inputs=paper+body+step", "dnn.epochs=2")
    X, _, run_id, runs = load_arrays(pipeline["dataset"], cfg)
    names = column_names(("theta_r", "dtheta_r", "T_int", "T_intd", "body", "control_step"))
    assert X.shape[1] == len(names) == 15 and names[12:] == ["mass", "height", "control_step"]
    with h5py.File(pipeline["dataset"]) as f:
        steps = f["samples/control_step"][()]
        keep = f["samples/solver_status"][()] == 0
    row = np.searchsorted(runs["run_id"], run_id)
    np.testing.assert_array_equal(X[:, 12], runs["mass"][row].astype(np.float32))
    np.testing.assert_array_equal(X[:, 13], runs["height"][row].astype(np.float32))
    np.testing.assert_array_equal(X[:, 14], steps[keep])
    idx = observation_index("paper+body+step")
    assert list(idx) == [*range(12), 15, 16, 17]  # after T_R_prev in the observation
    assert observation_index("paper") == slice(0, 12)

    folder, _ = train.run(cfg, dataset=pipeline["dataset"], root=root)
    with pytest.raises(ExoError) as exc:
        load_policy(folder, _cfg())
    msg = str(exc.value)
    assert "\n" not in msg and "paper+body+step" in msg and "dnn.inputs" in msg
    p = run_exo("evaluate", "--config", SMOKE, "--model", folder, root=root)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "paper+body+step" in p.stderr


def test_a_body_input_controller_sees_the_case_constants(pipeline, root, kernels):
    """In the loop the network gets the subject's mass and height and the control step:
    the hybrid's recorded network part O(k) is the policy evaluated (here, independently,
    by numpy) on the recorded robot state and torques plus exactly those constants, and not
    on another body's.  Tolerance 1e-9 N·m: the C and numpy networks agree to rounding
    (~1e-12 on torques of tens of N·m); another body moves O by far more."""
    from exo.config.registry import make_controller
    from exo.net.policy import load_policy
    from exo.sim.case import make_case
    from exo.sim.simulator import simulate
    from stages import train

    cfg = _cfg("dnn.inputs=paper+body+step", "dnn.epochs=2")
    folder, _ = train.run(cfg, dataset=pipeline["dataset"], root=root)
    policy, _ = load_policy(folder, cfg)
    case = make_case(cfg, mass=71.0, height=1.73, cycle_time=0.25, trajectory=0,
                     control_step=0.004)
    run = simulate(case, make_controller("hybrid", cfg, kernels, policy), kernels)
    s = run.series
    assert run.n_steps > 10

    def network_part(mass, height, step):
        x = np.column_stack([s["theta_r"], s["dtheta_r"], s["T_int"], s["T_intd"],
                             np.tile([mass, height, step], (run.n_steps, 1))])
        return np.array([policy(row) for row in x])

    np.testing.assert_allclose(s["O"], network_part(71.0, 1.73, 0.004), rtol=0, atol=1e-9)
    assert np.abs(s["O"] - network_part(90.0, 1.90, 0.004)).max() > 1e-3


# -- the runtime guard ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(pipeline):
    from exo.data.dataset import load_arrays
    from exo.learn.training import split_runs
    from exo.net.policy import load_policy

    cfg = _cfg()
    policy, meta = load_policy(pipeline["model"], cfg)
    X, _, run_id, runs = load_arrays(pipeline["dataset"], cfg)
    val = split_runs(run_id, runs, cfg)  # the envelope is the training split's
    return policy, meta, X[~val].astype(np.float64)


@pytest.mark.parametrize("kind", ["range", "mahalanobis"])
def test_the_guard_fires_far_outside_the_envelope_and_never_on_training_inputs(trained, kind):
    from exo.hybrid.learned import InputGuard
    from exo.pipeline.load import Guard

    policy, meta, X = trained
    g = InputGuard(Guard(enabled=True, kind=kind), policy)
    # every training input is inside (range: by construction of min/max; Mahalanobis:
    # the default threshold is 2 × the largest training d²)
    assert not any(g.outside(x) for x in X[:: max(1, len(X) // 2000)])
    far = X[0].copy()
    far[6] += 50 * (policy.input_scaler.hi[6] - policy.input_scaler.lo[6])  # T_int, ankle
    assert g.outside(far)
    nan = X[0].copy()
    nan[3] = np.nan
    assert g.outside(nan)
    assert meta["input_envelope"]["d2_max"] > 0


@pytest.mark.parametrize("kind", ["range", "mahalanobis"])
def test_the_c_guard_agrees_with_numpy(trained, kind):
    """policy.c's exo_guard against the numpy test, on inputs around the envelope's edge."""
    from exo.hybrid.learned import InputGuard
    from exo.net.policy import CPolicy
    from exo.pipeline.load import Guard

    policy, _, X = trained
    g = Guard(enabled=True, kind=kind, margin=0.0)
    slow, fast = InputGuard(g, policy), InputGuard(g, policy, CPolicy(policy))
    rng = np.random.default_rng(0)
    span = policy.input_scaler.hi - policy.input_scaler.lo
    scale = np.repeat([0.0, 0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0], 50)[:, None]
    xs = X[rng.integers(len(X), size=400)] + scale * rng.normal(0, 1, (400, X.shape[1])) * span
    verdicts = [slow.outside(x) for x in xs]
    assert [fast.outside(x) for x in xs] == verdicts
    assert 20 < sum(verdicts) < 380  # both kinds of answer are exercised


def _guarded(cfg_overrides, policy, kernels, name="hybrid"):
    from exo.config.registry import make_controller

    cfg = validate(apply_overrides(resolved_dict(_cfg()), cfg_overrides))
    return make_controller(name, cfg, kernels, policy)


def test_guard_off_is_bit_identical_and_a_silent_guard_changes_nothing(trained, kernels):
    from exo.hybrid.learned import GuardedController, HybridController
    from exo.sim.case import make_case
    from exo.sim.simulator import simulate

    policy, _, _ = trained
    case = make_case(_cfg(), mass=80, height=1.9, cycle_time=1.0, trajectory=3, disturbance=True,
                     control_step=_cfg().simulate.control_step)
    off = _guarded([], policy, kernels)
    assert type(off) is HybridController
    plain = simulate(case, off, kernels)
    # a guard that never fires (a huge margin) must not touch a single bit
    silent = _guarded(["guard.enabled=true", "guard.margin=1e6"], policy, kernels)
    assert isinstance(silent, GuardedController)
    guarded = simulate(case, silent, kernels)
    assert silent.fired == 0 and guarded.meta["guard_fires"] == 0
    for k in ("T_R", "theta_r", "T_int", "O", "P", "I"):
        np.testing.assert_array_equal(guarded.series[k], plain.series[k])


@pytest.mark.parametrize("fallback", ["nmpc", "hold"])
def test_a_guard_that_always_fires_hands_over_to_its_fallback(trained, kernels, fallback):
    from exo.config.registry import make_controller
    from exo.sim.case import make_case
    from exo.sim.simulator import simulate

    policy, _, _ = trained
    case = make_case(_cfg(), mass=80, height=1.9, cycle_time=1.0, trajectory=3, disturbance=True,
                     control_step=_cfg().simulate.control_step)
    ctl = _guarded(["guard.enabled=true", "guard.kind=mahalanobis", "guard.threshold=1e-12",
                    f"guard.fallback={fallback}"], policy, kernels, "nmpc-dnn")
    run = simulate(case, ctl, kernels)
    assert ctl.fired == run.n_steps == case.n_steps
    if fallback == "nmpc":  # every step the expert's: the NMPC's own run, bit for bit
        nmpc = simulate(case, make_controller("nmpc", _cfg(), kernels), kernels)
        np.testing.assert_array_equal(run.series["T_R"], nmpc.series["T_R"])
    else:  # the previous output held from the start: zero torque throughout
        assert not run.series["T_R"].any()


# -- what the review found (keys, split, envelope, export) ------------------------------


def test_a_rounds_key_moves_with_what_its_rollouts_read_only():
    from exo.pipeline.keys import round_key

    def key(*o):
        return round_key(_cfg(*ROUND, *o), 1, "model", ["data"])

    base = key()
    for same in ("dagger.rounds=3", "dagger.epochs=50", "dagger.evaluate_rounds=false",
                 "dagger.rprop_lr=0.01", "guard.enabled=true", "dnn.epochs=7",
                 "evaluation.n_cycles=3", "dataset.bodies=[{mass: 70, height: 1.7}]"):
        assert key(same) == base, same
    for other in ("dagger.sampling.runs=3", "dagger.sampling.seed=5", "dagger.controller=nmpc-dnn",
                  "hybrid.kp=0.3", "dataset.control_steps=[0.004]", "straps.stiffness=[900,900,900]"):
        assert key(other) != base, other


def test_each_dataset_is_split_on_its_own(pipeline, dagger_round):
    """The gen-data set's validation runs in a DAgger round are exactly round 0's."""
    from exo.learn.training import prepare

    cfg = _cfg()
    r1 = dagger_round["summary"]["rounds"][1]
    Xtr0, _, Xva0, _, sx, sy, _ = prepare([pipeline["dataset"]], cfg)
    Xtr1, _, Xva1, *_ = prepare([pipeline["dataset"], r1["dataset"]], cfg, (sx, sy))
    np.testing.assert_array_equal(Xva1[: len(Xva0)], Xva0)
    np.testing.assert_array_equal(Xtr1[: len(Xtr0)], Xtr0)


def test_the_range_guard_uses_the_training_inputs_not_the_warm_start_scalers(dagger_round):
    from exo.hybrid.learned import InputGuard
    from exo.net.policy import load_policy
    from exo.pipeline.load import Guard

    r = dagger_round["summary"]["rounds"]
    cfg = _cfg()
    p0, _ = load_policy(r[0]["model"], cfg)
    p1, m1 = load_policy(r[1]["model"], cfg)
    np.testing.assert_array_equal(p1.input_scaler.lo, p0.input_scaler.lo)  # warm start
    env = m1["input_envelope"]
    g = InputGuard(Guard(enabled=True, kind="range", margin=0.0), p1)
    assert np.all(g.lo <= np.asarray(env["lo"])) and np.all(g.hi >= np.asarray(env["hi"]))
    inside = np.asarray(env["hi"])  # the training maximum itself is inside
    assert not g.outside(inside)


def test_export_documents_body_inputs(pipeline, root, tmp_path):
    from stages import export, train

    cfg = _cfg("dnn.inputs=paper+body", "dnn.epochs=2")
    folder, _ = train.run(cfg, dataset=pipeline["dataset"], root=root)
    out, _ = export.run(cfg, model=folder, precision="float64", out=tmp_path / "exp", root=root)
    header = (out / "exo_hybrid.h").read_text()
    assert "#define EXO_N_IN 14" in header
    assert "x[12]  mass  the subject's body mass, kg" in header
    assert "x[13]  height  the subject's height, m" in header


def test_the_exported_envelope_is_the_dagger_models_own(dagger_round, tmp_path):
    """After a round the training inputs exceed the warm-started scalers; the exported
    EXO_X_MIN/MAX must be the model's recorded input_envelope, not its scaler's range."""
    import re

    from stages import export

    model = Path(dagger_round["summary"]["rounds"][1]["model"])
    meta = json.loads((model / "model.json").read_text())
    env, sx = meta["input_envelope"], meta["input_scaler"]
    assert env["lo"] != sx["lo"] or env["hi"] != sx["hi"]  # the case the export must get right
    folder, _ = export.run(dagger_round["cfg"], model=model, precision="float64",
                           out=tmp_path / "c", fmt="c")
    src = (folder / "exo_hybrid.c").read_text()

    def array(name):
        body = re.search(rf"{name}\[EXO_N_IN\] = \{{([^}}]*)\}}", src).group(1)
        return [float(x) for x in body.split(",")]

    # float64 literals are printed as repr: they read back exactly
    assert array("EXO_X_MIN") == env["lo"]
    assert array("EXO_X_MAX") == env["hi"]


@pytest.mark.parametrize("engine", ["python", "compiled"])
def test_the_envelope_report_counts_the_steps_the_network_did_not_know(pipeline, kernels,
                                                                        engine):
    """A run's ``outside_envelope_pct`` (the guard's test, whether the guard is on or not)
    is the share of steps whose input, as the network saw it step by step (captured here
    in the Python loop), the test puts outside; a squat four times faster than the family's
    fastest leaves the envelope on some steps, a training squat stays inside; the report
    says so in its own section."""
    from exo.config.registry import make_controller
    from exo.net.policy import load_policy
    from exo.sim.case import make_case
    from exo.sim.simulator import simulate

    cfg = _cfg()
    policy, _ = load_policy(pipeline["model"], cfg)
    shares = {}
    for label, cycle in (("training", 1.5), ("fast", 0.375)):
        case = make_case(cfg, mass=60.0, height=1.65, cycle_time=cycle, trajectory=0,
                         control_step=0.002)
        ctl = make_controller("hybrid", cfg, kernels, policy)
        seen = []
        if engine == "python":
            step = ctl.step

            def logged(obs, _step=step, _ctl=ctl, _seen=seen):
                _seen.append(obs.vector[_ctl.index].copy())
                return _step(obs)

            ctl.step = logged
        run = simulate(case, ctl, kernels, engine=engine)
        shares[label] = run.meta["outside_envelope_pct"]
        if engine == "python":
            out = [ctl.envelope.outside(x) for x in seen]
            assert shares[label] == pytest.approx(100 * np.mean(out), abs=1e-12)
    assert shares["training"] == 0.0
    assert shares["fast"] > 0.0
    report = (pipeline["report"] / "report.md").read_text()
    assert "## What the network knew" in report
