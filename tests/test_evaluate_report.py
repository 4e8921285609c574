"""`exo evaluate` and `exo report` on the smoke pipeline, through the real CLI."""

import json
import shutil

import h5py
import numpy as np
from conftest import SMOKE, run_exo
from matplotlib import colormaps
from matplotlib.colors import LogNorm
from matplotlib.image import imread

from exo.config.names import CONTROLLER_LABELS as LABELS
from exo.config.names import EVALUATED
from exo.hybrid.learned import DnnController, HybridController
from exo.model.chain import JOINTS
from exo.net.policy import load_policy
from exo.pipeline.load import Hybrid, load_config
from exo.sim.case import make_case
from exo.sim.metrics import high_frequency_share, reversal_share, run_metrics
from exo.sim.protocol import Observation
from exo.sim.simulator import RunResult, simulate

FIGURES = ("fig4_training_mse.png", "fig5_tracking.png", "fig6_hybrid_split.png",
           "fig7_robot_states.png", "fig8_human_torque.png", "population_cycle_time.png",
           "population_disturbance.png")


DPI = 150
"""The report's figures' resolution (exo.report.figures), dots per inch."""
C0, C1, C2 = (31, 119, 180), (255, 127, 14), (44, 160, 44)
"""matplotlib's first three default line colours: hybrid, NMPC-DNN, NMPC in Fig. 5."""


def _rgb(path):
    """A PNG as an (H, W, 3) array of 0..255 integers."""
    return np.round(imread(path)[..., :3] * 255).astype(int)


def _near(img, rgb, tol):
    return np.abs(img - np.asarray(rgb)).max(axis=-1) <= tol


def test_figures_are_drawn_at_their_size_with_the_data_in_every_panel(pipeline):
    """Each fixed-size figure's pixel size is its figsize × DPI (6.5 × 4 in for Fig. 4,
    15 × 4.4 in for the three-panel ones), and Fig. 5 has every controller's line in each
    joint's panel, not only in the legend."""
    rep = pipeline["report"]
    assert _rgb(rep / "fig4_training_mse.png").shape == (4 * DPI, round(6.5 * DPI), 3)
    for fig in FIGURES[1:5]:
        assert _rgb(rep / fig).shape == (round(4.4 * DPI), 15 * DPI, 3), fig
    img = _rgb(rep / "fig5_tracking.png")
    h, w, _ = img.shape
    panels = [img[: int(0.85 * h), k * w // 3:(k + 1) * w // 3] for k in range(3)]  # legend below
    for k, panel in enumerate(panels):
        # a 1-pt line at 150 dpi spans about 2 px; 8 of 255 per channel allows its
        # anti-aliased core, 100 px is a few percent of a line across the panel (measured
        # 250 to 3,600 per line on the smoke run), far above the legend's handful
        for name, rgb in (("desired", (0, 0, 0)), ("hybrid", C0), ("NMPC-DNN", C1), ("NMPC", C2)):
            assert _near(panel, rgb, 8).sum() >= 100, (JOINTS[k], name)


def test_population_maps_colour_each_cell_by_its_metrics(pipeline):
    """Every stable cell's colour in the robustness maps is the colour map's value of the
    cell's worst-joint error over its bound, recomputed here from metrics.json."""
    pop = json.loads((pipeline["evaluate"] / "metrics.json").read_text())["population"]
    # smoke: 2 heights × 2 BMI × (1 cycle time + 1 disturbance scale), 1 held-out trajectory
    assert len(pop["cells"]) == 8 and pop["tasks"] == 8
    assert set(pop["envelope"]) == set(EVALUATED)  # the population's default list
    cmap, norm = colormaps["RdYlGn_r"], LogNorm(vmin=0.1, vmax=10)
    bounds = np.asarray(pop["error_bounds"])
    checked = 0
    for which, name in (("cycle", "population_cycle_time.png"),
                        ("disturbance", "population_disturbance.png")):
        img = _rgb(pipeline["report"] / name)
        for cell in (c for c in pop["cells"] if which in c["maps"]):
            for ctl, m in cell["controllers"].items():
                if m["diverged"] or m["worst_relative_error"] is None:
                    continue
                ratio = max(np.asarray(m["worst_relative_error"]) / bounds)
                rgb = np.round(np.asarray(cmap(norm(np.clip(ratio, 0.1, 10)))[:3]) * 255)
                # ±1 per channel: the PNG's 8-bit rounding; a cell is about 21,000 px on the
                # smoke maps, 5,000 leaves room for its printed value and the grid lines
                assert _near(img, rgb, 1).sum() >= 5000, (which, cell["cell"], ctl, ratio)
                checked += 1
    assert checked >= 20  # 8 cells × 5 controllers less the diverged ones


def test_stored_metrics_are_the_stored_series_rms(pipeline):
    """metrics.json against results.h5, by a formula of its own: RMS as ‖x‖₂ / √n (BLAS
    nrm2, a scaled sum, not the mean of squares); and the report's per-controller table
    shows the same numbers."""
    m = json.loads((pipeline["evaluate"] / "metrics.json").read_text())

    def rms(x):
        return np.linalg.norm(x, axis=0) / np.sqrt(len(x))

    with h5py.File(pipeline["evaluate"] / "results.h5") as f:
        alone = f["unseen/none/T_H"][()]
        series = {name: {k: f[f"unseen/{name}/{k}"][()] for k in ("T_int", "T_intd", "T_H", "T_R")}
                  for name in ("nmpc", "nmpc-dnn", "hybrid")}
    md = (pipeline["report"] / "report.md").read_text().splitlines()
    for name, s in series.items():
        c = m["controllers"][name]
        assert c["outcome"] == "ok", name
        err, th, th0 = rms(s["T_int"] - s["T_intd"]), rms(s["T_H"]), rms(alone[: len(s["T_H"])])
        # both sides are float64 sums of a few thousand squares: they agree to ~n·eps ≈ 1e-13
        np.testing.assert_allclose(c["rms_tracking_error"], err, rtol=1e-12)
        np.testing.assert_allclose(c["human_rms_torque_alone"], th0, rtol=1e-12)
        np.testing.assert_allclose(c["human_torque_reduction_pct"], 100 * (1 - th / th0),
                                   rtol=1e-10, atol=1e-10)
        # the report prints 2 and 1 decimals: agreement within half the last printed digit
        row = next(r for r in md if r.startswith(f"| {LABELS[name]} |")).split(" | ")
        shown_err = np.array([float(x) for x in row[2].split(" / ")])
        shown_red = np.array([float(x) for x in row[3].split(" / ")])
        assert np.all(np.abs(shown_err - err) <= 0.005 + 1e-9), (name, row)
        assert np.all(np.abs(shown_red - 100 * (1 - th / th0)) <= 0.05 + 1e-9), (name, row)
        # smoothness, recomputed from the recorded T_R with the closed-form-tested functions
        h = m["case"]["control_step"]
        for col, value in ((4, reversal_share(s["T_R"])), (5, high_frequency_share(s["T_R"], h))):
            shown = np.array([float(x) for x in row[col].split(" / ")])
            assert np.all(np.abs(shown - value) <= 0.05 + 1e-9), (name, col, row)
    assert "30.9 / 41.8 / 29.7" in "\n".join(md)  # the paper's reductions, beside this run's
    # the expert per control step, from the dataset: every run counted once
    at = md.index("## The expert per control step (training data)")
    rows = [r for r in md[at:at + 12] if r.startswith("| ") and " ms |" in r]
    from exo.pipeline.keys import dataset_path

    with h5py.File(dataset_path(load_config(SMOKE), pipeline["root"])) as f:
        n_runs = len(f["runs/run_id"])
    assert sum(int(r.split(" | ")[1].replace(",", "")) for r in rows) == n_runs


def test_run_metrics_of_a_closed_form_series():
    """exo.sim.metrics on sines over whole periods, whose RMS is amplitude / √2 exactly: the
    tracking error, the reduction 100 (1 − B / C) and the step-time quantiles of a known
    set."""
    n = 1000  # 10 periods of 100 samples: Σ sin² = n / 2 exactly in exact arithmetic
    t = np.arange(n) * 0.002
    wave = np.sin(2 * np.pi * np.arange(n) / 100)[:, None] * np.ones(3)
    a, b, c = np.array([1.0, 2.0, 3.0]), np.array([4.0, 6.0, 9.0]), np.array([8.0, 10.0, 12.0])
    step = np.linspace(1e-6, 2e-6, n)  # median 1.5 µs, p95 1.95 µs (linear interpolation)
    series = {"t": t, "T_int": 5 + a * wave, "T_intd": np.full((n, 3), 5.0), "T_H": b * wave,
              "step_time": step, "solver_time": np.full(n, np.nan)}
    run = RunResult(series, controller="hybrid")
    alone = RunResult({"t": t, "T_H": c * wave})
    out = run_metrics(run, alone)
    # float64 rounding of 1,000-term sums: ~1e-13 relative, 1e-12 leaves a margin
    np.testing.assert_allclose(out["rms_tracking_error"], a / np.sqrt(2), rtol=1e-12)
    np.testing.assert_allclose(out["human_torque_reduction_pct"], 100 * (1 - b / c), rtol=1e-12)
    np.testing.assert_allclose(out["step_time_median_us"], 1.5, rtol=1e-12)
    np.testing.assert_allclose(out["step_time_p95_us"], 1.95, rtol=1e-12)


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
    case = make_case(cfg, mass=80, height=1.9, cycle_time=1.0, trajectory=3, disturbance=True,
                     control_step=cfg.simulate.control_step)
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


def test_goals_expected_comes_from_the_config(pipeline, tmp_path):
    """smoke.yaml sets report.goals_expected: false: its misses read "no (not expected
    here)"; overriding it to true makes another report (the setting is in the report's key)
    with misses as "NO", and leaves the first one as it was."""
    # on a copy of the pipeline's store: the second report must not land in the shared one
    root = tmp_path / "store"
    shutil.copytree(pipeline["root"], root, symlinks=True)
    env = {"EXO_ARTIFACTS": str(root)}
    rep = root / "report" / pipeline["report"].name
    assert "paper vs this run" in pipeline["out"]["report"]
    assert "shrunken run" in pipeline["out"]["report"]
    table = json.loads((rep / "table.json").read_text())
    assert table["goals_expected"] is False
    missed = [g for g, _, ok in table["goals"] if not ok]
    md = (rep / "report.md").read_text()
    assert all(f"| {g} |" in md for g in missed)
    assert md.count("no (not expected here)") == len(missed)
    p = run_exo("report", "--config", str(SMOKE), "--set", "report.goals_expected=true", env=env)
    assert p.returncode == 0, p.stderr
    assert "shrunken run" not in p.stdout and rep.name not in p.stdout.replace("\n", "")
    other = next(f for f in rep.parent.iterdir() if not f.name.startswith(".") and f != rep)
    assert json.loads((other / "table.json").read_text())["goals_expected"] is True
    md = (other / "report.md").read_text()
    assert "not expected" not in md
    assert sum(ln.endswith("| NO |") for ln in md.splitlines()) >= len(missed)
    assert json.loads((rep / "table.json").read_text())["goals_expected"] is False
    p = run_exo("report", "--config", str(SMOKE), env=env)  # the first one, as it was
    assert p.returncode == 0 and "shrunken run" in p.stdout and rep.name in p.stdout.replace("\n", "")
