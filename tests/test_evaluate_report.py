"""`exo evaluate` and `exo report` on the smoke pipeline, through the real CLI."""

import json

import h5py
import numpy as np
from conftest import SMOKE, run_exo

from exo.config import Hybrid, load_config
from exo.controllers import DnnController, HybridController
from exo.policy import load_policy
from exo.simulator import Observation, make_case, simulate

FIGURES = ("fig4_training_mse.png", "fig5_tracking.png", "fig6_hybrid_split.png",
           "fig7_robot_states.png", "fig8_human_torque.png", "population_cycle_time.png",
           "population_disturbance.png")


def test_every_figure_and_metric_exists(pipeline):
    rep = pipeline["report"]
    for fig in FIGURES:
        assert (rep / fig).stat().st_size > 5000, fig
    md = (rep / "report.md").read_text()
    assert "Paper vs this run" in md and "30.9 / 41.8 / 29.7" in md
    assert (rep / "report.html").read_text().startswith("<html>")
    m = json.loads((pipeline["evaluate"] / "metrics.json").read_text())
    for key in ("cpu", "case", "controllers", "population", "compute_ratio",
                "compute_reduction_pct"):
        assert key in m, key
    for name in ("nmpc", "nmpc-dnn", "hybrid"):
        c = m["controllers"][name]
        for key in ("rms_tracking_error", "rms_T_intd", "human_rms_torque",
                    "human_torque_reduction_pct", "step_time_median_us", "step_time_p95_us"):
            assert len(np.atleast_1d(c[key])) in (1, 3), (name, key)
    for key in ("rms_dnn_part", "rms_p_part", "rms_i_part"):
        assert len(m["controllers"]["hybrid"][key]) == 3
    pop = m["population"]
    # 2 heights × 2 BMI × (1 cycle time + 1 disturbance scale), 1 held-out trajectory each
    assert len(pop["cells"]) == 8 and pop["tasks"] == 8
    assert set(pop["envelope"]) == {"nmpc", "nmpc+pi", "pi", "nmpc-dnn", "hybrid"}
    assert "Population (SPEC §9)" in (rep / "report.md").read_text()
    assert "paper vs this run" in pipeline["out"]["report"]


def test_metrics_recomputed_from_results_match(pipeline):
    """RMS and reductions recomputed here from the stored series, by plain numpy."""
    m = json.loads((pipeline["evaluate"] / "metrics.json").read_text())
    with h5py.File(pipeline["evaluate"] / "results.h5") as f:
        alone = f["unseen/none/T_H"][()]
        for name in ("nmpc", "nmpc-dnn", "hybrid"):
            g = f[f"unseen/{name}"]
            err = g["T_int"][()] - g["T_intd"][()]
            rms_err = np.sqrt((err ** 2).mean(axis=0))
            th = np.sqrt((g["T_H"][()] ** 2).mean(axis=0))
            th0 = np.sqrt((alone[: len(g["T_H"])] ** 2).mean(axis=0))
            c = m["controllers"][name]
            np.testing.assert_allclose(c["rms_tracking_error"], rms_err, rtol=1e-12)
            np.testing.assert_allclose(c["human_torque_reduction_pct"], 100 * (1 - th / th0), rtol=1e-12)
            np.testing.assert_allclose(c["step_time_median_us"], np.median(g["step_time"][()]) * 1e6)


def test_cached_reruns_and_missing_or_mismatched_artifacts(pipeline, tmp_path):
    env = pipeline["env"]

    def exo(*args, env=env):
        return run_exo(*args, env=env)

    p = exo("evaluate", "--config", str(SMOKE))
    assert p.returncode == 0 and "cached" in p.stdout
    # a model trained on another input set
    p = exo("evaluate", "--config", str(SMOKE), "--set", "dnn.inputs=paper+prev",
            "--model", str(pipeline["model"]))
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "input set 'paper'" in lines[0], p.stderr
    # nothing generated yet in an empty root
    empty = {"EXO_ARTIFACTS": str(tmp_path)}
    for stage in ("evaluate", "report"):
        p = exo(stage, "--config", str(SMOKE), env=empty)
        lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
        assert p.returncode == 2 and len(lines) == 1, p.stderr
        assert "missing artifact" in lines[0] and "exo gen-data" in lines[0]


def test_hybrid_with_zero_gains_is_nmpc_dnn_exactly(pipeline, kernels):
    cfg = load_config(SMOKE)
    policy, meta = load_policy(pipeline["model"], cfg)
    case = make_case(cfg, mass=80, height=1.9, cycle_time=1.0, trajectory=3, disturbance=True)
    dnn = simulate(case, DnnController(policy, meta["input_set"]), kernels)
    hyb = simulate(case, HybridController(policy, meta["input_set"], Hybrid(kp=0.0, ki=0.0),
                                          cfg.straps.lever_arm), kernels)
    np.testing.assert_array_equal(dnn.series["T_R"], hyb.series["T_R"])
    np.testing.assert_array_equal(hyb.series["O"], hyb.series["T_R"])


def test_anti_windup_bounds_the_integral_under_saturation(pipeline):
    """A constant force error the saturated actuator cannot remove: without anti-windup
    the sum grows by e every step; with it, |K_I Σ| stays at the integral limit."""
    cfg = load_config(SMOKE)
    policy, meta = load_policy(pipeline["model"], cfg)
    lever = cfg.straps.lever_arm
    obs = Observation.make(0.0, np.radians([70, 60, -80]), np.zeros(3), np.array([30.0, 80, -60]),
                           np.array([0.0, 60, -90]), np.zeros(3), lever)
    e = obs.fint - obs.fintd
    free = HybridController(policy, meta["input_set"], Hybrid(output_limit=20.0), lever)
    aw = HybridController(policy, meta["input_set"],
                          Hybrid(output_limit=20.0, anti_windup=True, integral_limit=15.0), lever)
    for c in (free, aw):
        c.reset(None)
        for _ in range(400):
            u = c.step(obs)
            assert np.all(np.abs(u) <= 20.0 + 1e-12)
    np.testing.assert_allclose(free.integral_sum, 400 * e, rtol=1e-12)
    assert np.all(np.abs(0.13 * aw.integral_sum) <= 15.0 + 1e-9)
