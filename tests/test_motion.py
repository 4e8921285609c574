"""Recorded motion (exo.motion.recorded): reading OpenSim and CSV files, the coordinate maps, the
zero-lag filter and its derivatives, segmentation, the checks, and the .mot exo writes,
read back by exo and by OpenSim's own reader."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, run_exo

from exo.motion.files import read_table, write_mot
from exo.motion.recorded import MotionError, lowpass, lowpass_gain, segment
from exo.motion.recorded import (
    load_recording as _load_recording,
)
from exo.pipeline.load import load_config

PAPER = REPO / "configs" / "paper.yaml"
CFG = load_config(PAPER)
LOWER, UPPER = CFG.simulation.joint_lower_deg, CFG.simulation.joint_upper_deg
OPENCAP = Path(__file__).parent / "data" / "opencap_squats1.mot"


def load(path, motion=None, height=1.75, step=0.002, units=None):
    return _load_recording(path, motion or CFG.motion, height=height, step=step, units=units,
                           lower_deg=LOWER, upper_deg=UPPER)


def motion(**kw):
    return CFG.motion.model_copy(update=kw)


def write_table(path: Path, t, cols: dict, header="inDegrees=yes", sep="\t", kind="mot",
                bom=False):
    names = ["time", *cols]
    rows = [sep.join(f"{v:.9f}" for v in row) for row in np.column_stack([t, *cols.values()])]
    if kind in ("mot", "sto"):
        text = f"test\nversion=1\nnRows={len(t)}\n{header}\nendheader\n"
    else:
        text = f"# {header}\n" if header else ""
    text += sep.join(names) + "\n" + "\n".join(rows) + "\n"
    path.write_text(("\ufeff" if bom else "") + text, encoding="utf-8")
    return path


def squat_angles(t, depth=(100.0,), period=2.0):
    """Knee flexion in squats of ``period`` s with depths ``depth`` (raised cosines)
    between standing pauses; ankle and hip follow (a plausible squat)."""
    knee = np.zeros_like(t)
    for k, d in enumerate(depth):
        a = 0.5 + k * (period + 0.5)
        inside = (t >= a) & (t < a + period)
        knee[inside] = d * 0.5 * (1 - np.cos(2 * np.pi * (t[inside] - a) / period))
    return {"ankle": 0.3 * knee, "knee": knee, "hip": 0.9 * knee, "pelvis": -0.3 * knee,
            "lumbar": -0.1 * knee}


def model_columns(a: dict, knee_sign: int) -> dict:
    return {"pelvis_tilt": a["pelvis"], "hip_flexion_r": a["hip"],
            "knee_angle_r": knee_sign * a["knee"], "ankle_angle_r": a["ankle"],
            "lumbar_extension": a["lumbar"]}


# -- conversion ---------------------------------------------------------------------------


@pytest.mark.parametrize("model,knee_sign", [("gait2392", -1), ("gait2354", -1),
                                             ("rajagopal", 1), ("lai_uhlrich", 1)])
def test_known_sines_convert_to_the_expected_three_link_angles(tmp_path, model, knee_sign):
    """θ1 = 90° − dorsiflexion, θ2 = knee flexion (gait23xx store it negative),
    θ3 = 90° + pelvis_tilt + lumbar_extension − θ1 − θ2.  Unfiltered, so the only error is
    the quintic spline's at 100 Hz on 0.5 Hz sines: ~(2π·0.5·0.01)⁶ relative, below 1e-6°."""
    t = np.arange(0, 4.0, 0.01)
    w = 2 * np.pi * 0.5
    a = {"ankle": 20 + 10 * np.sin(w * t), "knee": 60 + 40 * np.sin(w * t),
         "hip": 50 + 30 * np.sin(w * t + 0.3), "pelvis": -10 + 5 * np.sin(w * t),
         "lumbar": 4 * np.cos(w * t)}
    f = write_table(tmp_path / "sines.mot", t, model_columns(a, knee_sign))
    rec = load(f, motion(model=model, cutoff_hz=None), step=0.01)
    th = np.degrees(rec.theta)
    tt = rec.t
    ank = 20 + 10 * np.sin(w * tt)
    knee = 60 + 40 * np.sin(w * tt)
    trunk = -10 + 5 * np.sin(w * tt) + 4 * np.cos(w * tt)
    np.testing.assert_allclose(th[:, 0], 90 - ank, atol=1e-6)
    np.testing.assert_allclose(th[:, 1], knee, atol=1e-6)
    np.testing.assert_allclose(th[:, 2], 90 + trunk - (90 - ank) - knee, atol=1e-6)
    # the derivative is the spline's: against the analytic one, inside the ends
    inner = slice(20, -20)
    np.testing.assert_allclose(rec.dtheta[inner, 1], np.radians(40 * w * np.cos(w * tt[inner])),
                               rtol=0, atol=1e-5)
    assert rec.model == model


def test_auto_model_by_the_knee_sign_and_says_so(tmp_path):
    t = np.arange(0, 4.0, 0.01)
    a = squat_angles(t)
    for sign, model in ((-1, "gait2392"), (1, "rajagopal")):
        rec = load(write_table(tmp_path / f"s{sign}.mot", t, model_columns(a, sign)))
        assert rec.model == model
        assert any(f"model: {model}" in n for n in rec.notes)
        np.testing.assert_allclose(np.degrees(rec.theta[:, 1]).max(), 100, atol=1.0)


def test_the_left_side_and_the_mean_of_both(tmp_path):
    t = np.arange(0, 4.0, 0.01)
    a = squat_angles(t)
    cols = model_columns(a, 1)
    cols.update({"hip_flexion_l": a["hip"], "knee_angle_l": 0.8 * a["knee"],
                 "ankle_angle_l": a["ankle"]})
    f = write_table(tmp_path / "both.mot", t, cols)
    knee = {side: np.degrees(load(f, motion(side=side, model="rajagopal")).theta[:, 1]).max()
            for side in ("r", "l", "mean")}
    assert knee["r"] == pytest.approx(100, abs=1) and knee["l"] == pytest.approx(80, abs=1)
    assert knee["mean"] == pytest.approx(90, abs=1)


def test_a_user_map_for_another_model(tmp_path):
    t = np.arange(0, 4.0, 0.01)
    a = squat_angles(t)
    f = write_table(tmp_path / "custom.csv", t, {"KneeFlex": a["knee"], "AnkleDF": -a["ankle"],
                                                 "HipFlex": a["hip"]}, header="inDegrees=yes",
                    sep=",", kind="csv")
    cfg = load_config(PAPER, ["motion.model=custom", "motion.coordinates={"
                              "ankle_dorsiflexion: {column: AnkleDF, sign: -1}, "
                              "knee_flexion: {column: KneeFlex}, hip_flexion: {column: HipFlex}}"])
    rec = load(f, cfg.motion)
    # no pelvis: θ3 = lumbar (none) − hip flexion, the trunk relative to the thigh
    th = np.degrees(rec.theta)
    k = int(np.argmax(th[:, 1]))
    assert th[k, 0] == pytest.approx(90 - 30, abs=0.5)
    assert th[k, 2] == pytest.approx(-90, abs=0.5)


# -- what exo writes, read back -------------------------------------------------------------


def test_a_mot_written_by_exo_reads_back_to_the_same_angles(tmp_path):
    t = np.arange(0, 3.0, 0.002)
    th = np.column_stack([np.radians(90 - 20 * np.sin(t) ** 2), np.radians(80 * np.sin(t) ** 2),
                          np.radians(-70 * np.sin(t) ** 2)])
    for model in ("gait2392", "rajagopal"):
        f = write_mot(tmp_path / f"run_{model}.mot", t, th, th + 0.01, model, 1.75)
        rec = load(f, motion(model=model, cutoff_hz=None))
        # written with 8 decimals of a degree: 1e-8° after the round trip
        np.testing.assert_allclose(rec.theta, th, atol=np.radians(1e-7))


def _opensim_read(path: Path) -> dict:
    """OpenSim's own reader, in a process of its own (its libraries and CasADi's clash in one)."""
    code = ("import json, sys\nimport opensim as osim\n"
            "tab = osim.TimeSeriesTable(sys.argv[1])\n"
            "labels = list(tab.getColumnLabels())\n"
            "print(json.dumps({'time': list(tab.getIndependentColumn()),"
            " 'inDegrees': tab.getTableMetaDataAsString('inDegrees'),"
            " 'columns': {l: list(tab.getDependentColumn(l).to_numpy()) for l in labels}}))\n")
    p = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True)
    if p.returncode != 0 and "No module named 'opensim'" in p.stderr:
        pytest.skip("opensim is not installed (pip install -e '.[dev]')")
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def test_opensim_reads_the_mot_exo_writes(tmp_path):
    t = np.arange(0, 2.0, 0.01)
    th = np.column_stack([np.radians(90 - 25 * np.sin(t)), np.radians(90 * np.sin(t)),
                          np.radians(-80 * np.sin(t))])
    f = write_mot(tmp_path / "run.mot", t, th, th * 1.01, "gait2392", 1.8)
    osim = _opensim_read(f)
    assert osim["inDegrees"] == "yes"
    np.testing.assert_allclose(osim["time"], t, atol=1e-12)
    c = osim["columns"]
    np.testing.assert_allclose(c["knee_angle_r"], -np.degrees(th[:, 1]), atol=1e-7)
    np.testing.assert_allclose(c["ankle_angle_l"], 90 - np.degrees(th[:, 0]), atol=1e-7)
    np.testing.assert_allclose(c["exo_knee_angle_r"], -np.degrees(th[:, 1] * 1.01), atol=1e-7)
    # the trunk: pelvis_tilt + lumbar = φ3 − 90°
    np.testing.assert_allclose(np.add(c["pelvis_tilt"], c["lumbar_extension"]),
                               np.degrees(th.sum(axis=1)) - 90, atol=1e-7)


@pytest.mark.skipif(not OPENCAP.is_file(), reason="the OpenCap squat recording is not in tests/data")
def test_the_importer_agrees_with_opensims_reader_on_a_recorded_file():
    """OpenCap's recorded squats (LaiUhlrich model, 35 coordinates and time): exo's reader and
    OpenSim's give the same numbers for every column."""
    osim = _opensim_read(OPENCAP)
    table = read_table(OPENCAP)
    assert table.in_degrees and len(table.columns) == len(osim["columns"]) == 35  # + time
    np.testing.assert_array_equal(table.time, osim["time"])
    for name, values in osim["columns"].items():
        np.testing.assert_allclose(table.columns[name], values, rtol=1e-12, err_msg=name)


@pytest.mark.skipif(not OPENCAP.is_file(), reason="the OpenCap squat recording is not in tests/data")
def test_a_recorded_subjects_squats_are_found():
    rec = load(OPENCAP, height=1.75)
    assert rec.model == "rajagopal"  # LaiUhlrich: knee flexion positive
    assert len(rec.cycles) >= 3
    for c in rec.cycles:
        assert 60 < c.depth_deg < 140 and 0.8 < c.duration < 4


# -- the filter and its derivatives ---------------------------------------------------------


def test_the_zero_lag_filter_halves_the_power_at_its_cutoff():
    """By design (the forward–backward pair's gain, Winter's correction) and measured on
    sines: 1/√2 at the cutoff, flat in the pass band, and no phase lag."""
    rate, fc = 100.0, 6.0
    assert lowpass_gain(np.array([fc]), rate, fc, 4)[0] == pytest.approx(1 / math.sqrt(2), abs=1e-9)
    assert lowpass_gain(np.array([1.0]), rate, fc, 4)[0] == pytest.approx(1.0, abs=1e-5)
    assert lowpass_gain(np.array([20.0]), rate, fc, 4)[0] < 1e-3
    t = np.arange(0, 20, 1 / rate)
    for f, gain in ((fc, 1 / math.sqrt(2)), (1.0, 1.0)):
        x = np.sin(2 * np.pi * f * t)
        y = lowpass(x, rate, fc, 4)
        mid = slice(len(t) // 4, 3 * len(t) // 4)
        amp = np.sqrt(2 * np.mean(y[mid] ** 2))
        assert amp == pytest.approx(gain, abs=2e-3), f
        # zero lag: the filtered sine is the input scaled, not shifted
        np.testing.assert_allclose(y[mid], gain * x[mid], atol=5e-3)


def test_derivatives_of_a_filtered_sine_match_the_analytic_ones(tmp_path):
    """A 1 Hz knee sine at 100 Hz through the 6 Hz filter (gain 1 − 1e-6 there): θ̇ and θ̈
    from the spline against A ω cos ωt and −A ω² sin ωt, away from the file's ends where
    the filter's padding rules; within 0.2 % of the amplitude."""
    t = np.arange(0, 6.0, 0.01)
    w, A = 2 * np.pi * 1.0, 40.0
    a = {"ankle": 10 + 0 * t, "knee": 60 + A * np.sin(w * t), "hip": 30 + 0 * t,
         "pelvis": 0 * t, "lumbar": 0 * t}
    rec = load(write_table(tmp_path / "sine.mot", t, model_columns(a, 1)), motion(model="rajagopal"))
    tt, inner = rec.t, (rec.t > 1.0) & (rec.t < 5.0)
    d1 = np.degrees(rec.dtheta[inner, 1])
    d2 = np.degrees(rec.ddtheta[inner, 1])
    np.testing.assert_allclose(d1, A * w * np.cos(w * tt[inner]), atol=2e-3 * A * w)
    np.testing.assert_allclose(d2, -A * w**2 * np.sin(w * tt[inner]), atol=2e-3 * A * w**2)


# -- segmentation -------------------------------------------------------------------------------


def test_five_squats_are_five_cycles_and_standing_still_none():
    t = np.arange(0, 14.0, 0.01)
    knee = squat_angles(t, depth=(90, 110, 70, 120, 100))["knee"]
    cycles = segment(t, knee, 20.0)
    assert [round(c.depth_deg) for c in cycles] == [90, 110, 70, 120, 100]
    # each cycle holds its whole squat: cut in the standing pause between two
    for k, c in enumerate(cycles):
        a = 0.5 + k * 2.5
        assert c.start <= a + 1e-9 and c.end >= a + 2.0 - 1e-9
    still = 2.0 + 0.5 * np.sin(2 * np.pi * 0.3 * t)  # sway of a degree or so
    assert segment(t, still, 20.0) == []


# -- bad input: one line, exit 2, nothing written ----------------------------------------------


def _drop(t, height):
    """The chain's hip drop below standing for ``_good``'s angles, m."""
    from exo.model.chain import WINTER_LENGTH

    a = squat_angles(t)
    th1, th2 = np.radians(90 - a["ankle"]), np.radians(a["knee"])
    L1, L2 = (f * height for f in WINTER_LENGTH[:2])
    return (L1 + L2) - (L1 * np.sin(th1) + L2 * np.sin(th1 + th2))


def _good(t):
    return model_columns(squat_angles(t), 1)


BAD = {
    "missing column": (lambda p, t: write_table(p, t, {k: v for k, v in _good(t).items()
                                                     if k != "knee_angle_r"}),
                       "no column 'knee_angle_r' to tell the model by (columns found: pelvis_tilt"),
    "no units": (lambda p, t: write_table(p, t, _good(t), header="version=1"),
                 "no inDegrees in the header and no unit in the column names"),
    # five header lines, the names on line 6: row 50 (the one going back) is line 57
    "time backwards": (lambda p, t: write_table(p, np.r_[t[:50], t[49] - 0.01, t[51:]], _good(t)),
                       "column 'time', line 57: time goes backwards"),
    "a long NaN run": (lambda p, t: write_table(p, t, {**_good(t), "knee_angle_r": np.where(
        (t > 1) & (t < 1.5), np.nan, _good(t)["knee_angle_r"])}), "a gap of 0.5"),
    "20 Hz": (lambda p, t: write_table(p, t[::5], {k: v[::5] for k, v in _good(t).items()}),
              "sampled at 20.0 Hz, below motion.min_rate_hz = 50 Hz"),
    "knee beyond the limits": (lambda p, t: write_table(
        p, t, {**_good(t), "knee_angle_r": 2 * _good(t)["knee_angle_r"]}), "θ2 (knee) = 16"),
    # the pelvis drops 0.9 m: further than a 1.5 m body's hip stands above the floor (0.80 m)
    "unreachable for the height": (lambda p, t: write_table(
        p, t, {**_good(t), "pelvis_ty": 1.0 - 0.9 * _drop(t, 1.5) / _drop(t, 1.5).max()}),
        "not a pose that body reaches"),
    "empty": (lambda p, t: (p.write_text(""), p)[1], "the file is empty"),
    "decimal commas": (lambda p, t: (p.write_text("# inDegrees=yes\ntime;knee_angle_r\n0,0;1,5\n"), p)[1],
                       "';'-separated with ',' in the values"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_files_are_one_line_exit_2_and_nothing_written(tmp_path, root, case):
    make, message = BAD[case]
    t = np.arange(0, 6.0, 0.01)
    suffix = ".csv" if case == "decimal commas" else ".mot"
    f = make(tmp_path / f"bad{suffix}", t)
    p = run_exo("motion", "import", str(f), "--config", PAPER, "--height", "1.5", root=root)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), p.stderr
    assert str(f) in lines[0]
    assert message in lines[0], lines[0]
    assert not (root / "motion").exists()


def test_short_gaps_are_interpolated_with_a_note(tmp_path):
    t = np.arange(0, 6.0, 0.01)
    cols = _good(t)
    knee = cols["knee_angle_r"].copy()
    knee[200:205] = np.nan
    f = write_table(tmp_path / "gap.mot", t, {**cols, "knee_angle_r": knee})
    rec = load(f)
    assert any("5 missing values interpolated" in n for n in rec.notes)
    ref = load(write_table(tmp_path / "nogap.mot", t, cols))
    np.testing.assert_allclose(rec.theta, ref.theta, atol=np.radians(0.5))


def test_csv_with_a_bom_or_semicolons_is_read_when_unambiguous(tmp_path):
    t = np.arange(0, 6.0, 0.01)
    ref = load(write_table(tmp_path / "ref.mot", t, _good(t)))
    for name, kw in (("bom.csv", {"sep": ",", "bom": True}), ("semi.csv", {"sep": ";"}),
                     ("tab.csv", {"sep": "\t"})):
        rec = load(write_table(tmp_path / name, t, _good(t), kind="csv", **kw))
        np.testing.assert_array_equal(rec.theta, ref.theta)
    # units from the column names, or from the flag
    cols = {f"{k} [deg]": v for k, v in _good(t).items()}
    rec = load(write_table(tmp_path / "units.csv", t, cols, header="", sep=",", kind="csv"))
    np.testing.assert_array_equal(rec.theta, ref.theta)
    rad = {k: np.radians(v) for k, v in _good(t).items()}
    rec = load(write_table(tmp_path / "rad.csv", t, rad, header="", sep=",", kind="csv"), units="rad")
    np.testing.assert_allclose(rec.theta, ref.theta, atol=1e-9)
    (tmp_path / "spaces.csv").write_text("# inDegrees=yes\ntime knee_angle_r\n0 1\n")
    with pytest.raises(MotionError, match="cannot tell the separator"):
        load(tmp_path / "spaces.csv")
    (tmp_path / "both.csv").write_text("# inDegrees=yes\ntime,a;b\n0,1;2\n")
    with pytest.raises(MotionError, match="cannot tell the separator"):
        load(tmp_path / "both.csv")


# -- the CLI ------------------------------------------------------------------------------------


def test_show_and_import_print_the_cycles_and_write_the_reference(tmp_path, root):
    t = np.arange(0, 14.0, 0.01)
    a = squat_angles(t, depth=(90, 110, 70, 120, 100))
    f = write_table(tmp_path / "five.mot", t, model_columns(a, -1))
    p = run_exo("motion", "show", str(f), "--config", PAPER, root=root, env={"COLUMNS": "200"})
    assert p.returncode == 0, p.stderr
    assert "5 squat cycle(s)" in p.stdout and "model gait2392" in p.stdout
    assert not (root / "motion").exists()  # show writes nothing
    p = run_exo("motion", "import", str(f), "--config", PAPER, "--mass", "70", "--height", "1.75",
                root=root, env={"COLUMNS": "200"})
    assert p.returncode == 0, p.stderr
    folder = next(d for d in (root / "motion").iterdir() if (d / "summary.json").is_file())
    summary = json.loads((folder / "summary.json").read_text())
    assert len(summary["cycles"]) == 5 and summary["body"] == {"mass": 70.0, "height": 1.75}
    assert (folder / "reference.mot").is_file() and (folder / "reference.h5").is_file()
    back = load(folder / "reference.mot", motion(model="rajagopal", cutoff_hz=None))
    ref = load(f, height=1.75)
    np.testing.assert_allclose(back.theta, ref.theta, atol=np.radians(1e-6))


# -- recorded squats in the pipeline ----------------------------------------------------------


def _two_squats(tmp_path) -> Path:
    t = np.arange(0, 6.0, 0.01)
    return write_table(tmp_path / "two.mot", t, model_columns(squat_angles(t, depth=(80, 95)), 1))


def test_simulate_runs_a_recorded_cycle_and_writes_its_mot(tmp_path, root):
    from conftest import SMOKE

    f = _two_squats(tmp_path)
    out = tmp_path / "out.mot"
    p = run_exo("simulate", "--config", SMOKE, "--controller", "nmpc", "--reference", f"{f}:2",
                "--mass", "70", "--height", "1.75", "--mot", out, root=root, env={"COLUMNS": "200"})
    assert p.returncode == 0, p.stderr
    assert f"recorded {f}:2 (" in p.stdout
    rec = load(f, height=1.75, step=0.002)
    a, b = rec.span(2)
    folder = Path(next(ln for ln in p.stdout.splitlines()
                       if ln.startswith("artifacts: ")).split("artifacts: ", 1)[1].strip())
    summary = json.loads((folder / "summary.json").read_text())
    # the run is the cycle: its duration and its reference, sample for sample
    assert summary["case"]["duration"] == pytest.approx((b - a) * 0.002)
    from exo.sim.h5io import read_group

    alone = read_group(folder / "run.h5", "alone")
    np.testing.assert_allclose(alone["theta_ref"], rec.theta[a:b], atol=1e-12)
    back = read_table(out)
    assert "exo_knee_angle_r" in back.columns and len(back.time) == b - a
    np.testing.assert_allclose(back.columns["knee_angle_r"], np.degrees(read_group(
        folder / "run.h5", "robot")["theta_h"][:, 1]), atol=1e-7)
    # a recorded squat sets its own timing: a --cycle-time beside it is refused
    p = run_exo("simulate", "--config", SMOKE, "--reference", str(f), "--cycle-time", "2",
                root=root)
    assert p.returncode == 2 and "--reference" in p.stderr
    # a cycle that is not there: one line, before any work
    p = run_exo("simulate", "--config", SMOKE, "--reference", f"{f}:3", root=root)
    assert p.returncode == 2 and "cycle 3 does not exist (cycles 1–2 found)" in p.stderr


def test_a_recorded_file_is_in_the_key_by_its_content(tmp_path):
    from exo.pipeline.keys import data_key
    from exo.pipeline.stage_graph import SIMULATE

    f = _two_squats(tmp_path)
    cfg = load_config(PAPER, [f"simulate.reference={f}:1"])
    k1 = SIMULATE.key(cfg)
    f.write_text(f.read_text().replace("0.000000000\t", "0.000000001\t", 1))
    assert SIMULATE.key(cfg) != k1
    # without a recorded squat the keys and the plan's hash are what they were before
    # recorded motion existed (the published paper dataset's plan hash)
    from exo.data.plan import plan, plan_hash

    paper = load_config(PAPER)
    assert "motion" not in SIMULATE.config(paper)
    assert plan_hash(plan(paper)) == "3db99c1ccc04308e"
    with_rec = load_config(PAPER, ["dataset.recorded=[{file: " + str(f) + ", cycle: 1, "
                                   "body: {mass: 70, height: 1.75}}]"])
    assert data_key(with_rec) != data_key(paper)
    specs = plan(with_rec)
    assert len(specs) == len(plan(paper)) + 3  # one per control step
    assert [s.trajectory for s in specs[-3:]] == [-1, -1, -1]
    assert {s.recorded for s in specs[-3:]} == {f"{f}:1"}


def test_evaluate_and_report_give_recorded_squats_rows_of_their_own(pipeline, tmp_path):
    from conftest import SMOKE, pipeline_copy

    f = _two_squats(tmp_path)
    root = pipeline_copy(pipeline, tmp_path / "root")
    rec = f"evaluation.recorded=[{{file: {f}, cycle: 1, body: {{mass: 70, height: 1.75}}}}]"
    p = run_exo("evaluate", "--config", SMOKE, "--set", rec, root=root, env={"COLUMNS": "200"})
    assert p.returncode == 0, p.stderr
    assert "recorded squats" in p.stdout
    folder = next(d for d in (root / "evaluate").iterdir() if (d / "metrics.json").is_file()
                  and any(r["file"] == str(f) for r in json.loads(
                      (d / "metrics.json").read_text()).get("recorded", [])))
    m = json.loads((folder / "metrics.json").read_text())
    r = m["recorded"][0]
    assert r["reference"] == f"{f}:1" and r["mass"] == 70.0
    assert set(r["controllers"]) == {"none", "nmpc", "nmpc+pi", "pi", "nmpc-dnn", "hybrid"}
    for name in ("nmpc", "hybrid"):
        assert (folder / "recorded" / "0" / f"{name}.mot").is_file()
        assert (folder / "unseen" / f"{name}.mot").is_file()
    p = run_exo("report", "--config", SMOKE, "--set", rec, root=root)
    assert p.returncode == 0, p.stderr
    texts = [(d / "report.md").read_text() for d in (root / "report").iterdir()
              if (d / "report.md").is_file()]
    text = next(t for t in texts if "two.mot:1" in t)
    assert "Recorded squats" in text and "70 kg / 1.75 m" in text


def test_what_a_newcomer_meets_is_read_or_refused_in_words(tmp_path):
    t = np.arange(0, 6.0, 0.01)
    good = _good(t)
    ref = load(write_table(tmp_path / "ref.mot", t, good))
    # 50 Hz is 1 / 0.02 s to rounding: accepted at min_rate_hz 50
    t50 = np.arange(0, 6.0, 0.02)
    assert load(write_table(tmp_path / "r50.mot", t50, {k: v[::2] for k, v in good.items()})).rate_hz \
        == pytest.approx(50)
    # --units against the file's own word is refused, not obeyed
    with pytest.raises(MotionError, match="the file says inDegrees=yes, the units given say rad"):
        load(tmp_path / "ref.mot", units="rad")
    # dropped frames: short ones interpolated with a note, long ones refused
    keep = np.ones(len(t), bool)
    keep[200:205] = False
    rec = load(write_table(tmp_path / "drop.mot", t[keep], {k: v[keep] for k, v in good.items()}))
    assert any("gap(s) in time" in n for n in rec.notes)
    keep[300:330] = False
    with pytest.raises(MotionError, match=r"0\.310 s without a sample"):
        load(write_table(tmp_path / "drop2.mot", t[keep], {k: v[keep] for k, v in good.items()}))
    # one leg only: the error says which side the file has
    left = {k.replace("_r", "_l"): v for k, v in good.items()}
    f = write_table(tmp_path / "left.mot", t, left)
    with pytest.raises(MotionError, match="the file has the other leg, use --side l"):
        load(f)
    with pytest.raises(MotionError, match=r"motion\.side mean needs both legs"):
        load(f, motion(side="mean", model="rajagopal"))
    np.testing.assert_array_equal(load(f, motion(side="l")).theta, ref.theta)
    # quoted names and values (a spreadsheet's CSV), and a [m] unit beside the angles' [deg]
    names = ["time", *good]
    rows = [",".join(f'"{v:.9f}"' for v in row) for row in np.column_stack([t, *good.values()])]
    (tmp_path / "q.csv").write_text("# inDegrees=yes\n" + ",".join(f'"{n}"' for n in names)
                                    + "\n" + "\n".join(rows) + "\n")
    np.testing.assert_array_equal(load(tmp_path / "q.csv").theta, ref.theta)
    cols = {f"{k} [deg]": v for k, v in good.items()} | {"pelvis_ty [m]": 1.0 + 0 * t}
    rec = load(write_table(tmp_path / "m.csv", t, cols, header="", sep=",", kind="csv"))
    np.testing.assert_array_equal(rec.theta, ref.theta)
    # a separator at the end of every line, and a cut-off last line, in words
    text = (tmp_path / "ref.mot").read_text().splitlines()
    (tmp_path / "trail.mot").write_text("\n".join(text[:6] + [ln + "\t" for ln in text[6:]]) + "\n")
    with pytest.raises(MotionError, match=r"line 7: .* a separator at the end of the line"):
        load(tmp_path / "trail.mot")
    (tmp_path / "cut.mot").write_text("\n".join([*text[:-1], text[-1][:20]]) + "\n")
    with pytest.raises(MotionError, match="the last line is cut off"):
        load(tmp_path / "cut.mot")
    # radians labelled as degrees: read, with a note
    rad = {k: np.radians(v) for k, v in good.items()}
    rec = load(write_table(tmp_path / "raddeg.mot", t, rad))
    assert any("radians labelled as degrees" in n for n in rec.notes)
    # an OpenSim file saved as .txt
    (tmp_path / "ref.txt").write_text((tmp_path / "ref.mot").read_text())
    np.testing.assert_array_equal(load(tmp_path / "ref.txt").theta, ref.theta)


def test_the_config_example_of_a_custom_map_loads(tmp_path):
    """docs/motion.md's example config is valid."""
    text = (REPO / "docs" / "motion.md").read_text()
    block = text.split("A model of your own, in a config:", 1)[1].split("```yaml", 1)[1].split("```")[0]
    f = tmp_path / "mine.yaml"
    f.write_text(block.replace("extends: paper.yaml", f"extends: {PAPER}"))
    cfg = load_config(f)
    assert cfg.motion.model == "custom" and cfg.motion.coordinates.ankle_dorsiflexion.sign == -1


def test_gen_data_rolls_out_recorded_squats_from_references_sent_to_its_workers(tmp_path, root):
    """dataset.recorded adds a run per control step, trajectory −1, its own duration; the
    workers get the references made where the plan was (a missing file there is no matter)."""
    import h5py
    from conftest import SMOKE

    from exo.motion.recorded import _PRELOADED, preload, recorded_trajectory, reference_label

    f = _two_squats(tmp_path)
    entry = f"dataset.recorded=[{{file: {f}, cycle: 2, body: {{mass: 70, height: 1.75}}}}]"
    p = run_exo("gen-data", "--config", SMOKE, "--set", entry, "--workers", "2", root=root)
    assert p.returncode == 0, p.stderr
    ds = next((root / "gen-data").glob("*/dataset.h5"))
    cfg = load_config(SMOKE, [entry])
    steps = cfg.dataset.control_steps
    with h5py.File(ds) as h:
        rec = h["runs/recorded"].asstr()[()]
        mine = rec == reference_label(f"{f}:2")  # the file by its name and content
        assert mine.any() and rec[mine][0].startswith("two.mot@")
        assert mine.sum() == len(steps)
        assert set(h["runs/trajectory"][()][mine]) == {-1}
        cycle = load(f, height=1.75, step=0.002).cycles[1]
        np.testing.assert_allclose(h["runs/n_samples"][()][mine],
                                   [round(cycle.duration / s) for s in steps], atol=1)
    # a preloaded reference is used as it is, file or no file
    ref = recorded_trajectory(f"{f}:2", cfg.motion, height=1.75, step=0.002,
                              lower_deg=LOWER, upper_deg=UPPER)
    try:
        preload({("gone.mot:1", 1.75, 0.002): ref})
        assert recorded_trajectory("gone.mot:1", cfg.motion, height=1.75, step=0.002,
                                   lower_deg=LOWER, upper_deg=UPPER) is ref
    finally:
        _PRELOADED.clear()
