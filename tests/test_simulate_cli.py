"""``exo simulate`` for every controller, as a newcomer uses it: the case it ran is printed
and recorded, a learned controller gives evaluate's unseen-case series, a model trained for
another plant is warned about."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SMOKE, pipeline_copy, run_exo

from exo.pipeline.load import load_config
from exo.sim.h5io import read_group


def _artifact(stdout: str):
    from pathlib import Path

    line = next(ln for ln in stdout.splitlines() if ln.startswith("artifacts: "))
    return Path(line.split("artifacts: ", 1)[1].strip())


def _unseen_args(cfg) -> list[str]:
    ev = cfg.evaluation
    return ["--mass", repr(ev.body.mass), "--height", repr(ev.body.height),
            "--cycle-time", repr(ev.cycle_time), "--cycles", str(ev.n_cycles),
            "--trajectory", str(ev.trajectory), "--control-step", repr(ev.control_step),
            "--disturbance" if ev.disturbance else "--no-disturbance"]


@pytest.mark.parametrize("controller", ["hybrid", "nmpc+pi"])
def test_simulate_gives_evaluates_unseen_case(pipeline, controller, tmp_path):
    cfg = load_config(SMOKE)
    p = run_exo("simulate", "--config", SMOKE, "--controller", controller,
                "--model", pipeline["model"], *_unseen_args(cfg),
                root=pipeline_copy(pipeline, tmp_path / "root"),
                env={"COLUMNS": "200"})
    assert p.returncode == 0, p.stderr
    assert "case: 80 kg / 1.9 m, 1.75 s cycle × 1, trajectory 3" in p.stdout, p.stdout
    folder = _artifact(p.stdout)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["case"]["mass"] == 80.0 and summary["case"]["trajectory"] == 3
    sim = read_group(folder / "run.h5", "robot")
    ev = read_group(pipeline["evaluate"] / "results.h5", f"unseen/{controller}")
    # the same case and the same controller in the same loop: every series to the last
    # bit, but the wall-clock step times
    for key in ("theta_h", "theta_r", "T_int", "T_intd", "T_R", "T_H"):
        np.testing.assert_array_equal(sim[key], ev[key], err_msg=key)


def test_every_controller_runs_and_the_alone_run_needs_no_model(pipeline, root, tmp_path):
    p = run_exo("simulate", "--config", SMOKE, "--controller", "none", "--cycles", "1",
                "--cycle-time", "1.25", root=root)
    assert p.returncode == 0, p.stderr
    copy = pipeline_copy(pipeline, tmp_path / "copy")
    for name in ("pi", "nmpc-dnn"):
        p = run_exo("simulate", "--config", SMOKE, "--controller", name, "--cycle-time", "1.25",
                    "--model", pipeline["model"], root=copy)
        assert p.returncode == 0, (name, p.stderr)


def test_a_model_for_another_robot_is_warned_about(pipeline, tmp_path):
    copy = pipeline_copy(pipeline, tmp_path / "copy")
    p = run_exo("simulate", "--config", SMOKE, "--controller", "hybrid", "--model",
                pipeline["model"], "--cycle-time", "1.25", "--set", "robot.masses=[2,3,4]",
                root=copy)
    assert p.returncode == 0, p.stderr
    warn = [ln for ln in p.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warn) == 1 and "trained for another plant" in warn[0], p.stderr
    assert "robot.masses" in warn[0]
    # the same model on its own plant: no warning
    p = run_exo("simulate", "--config", SMOKE, "--controller", "hybrid", "--model",
                pipeline["model"], "--cycle-time", "1.25", root=copy)
    assert p.returncode == 0 and "another plant" not in p.stderr, p.stderr


def test_a_learned_controller_without_a_model_names_the_command(root):
    p = run_exo("simulate", "--config", SMOKE, "--controller", "hybrid", "--set",
                "robot.masses=[2,3,4]", root=root)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "exo gen-data --config" in lines[0], p.stderr
    assert "--set 'robot.masses=[2,3,4]'" in lines[0] or "--set robot.masses=[2,3,4]" in lines[0]


def test_evaluate_runs_the_unseen_case_alone(pipeline, tmp_path):
    copy = pipeline_copy(pipeline, tmp_path / "copy")
    p = run_exo("evaluate", "--config", SMOKE, "--only", "unseen", root=copy,
                env={"COLUMNS": "200"})
    assert p.returncode == 0, p.stderr
    assert "unseen case" in p.stdout and "population:" not in p.stdout
    folder = _artifact(p.stdout)
    assert folder.name != pipeline["evaluate"].name  # its own artifact: the report's stays
    metrics = json.loads((folder / "metrics.json").read_text())
    full = json.loads((pipeline["evaluate"] / "metrics.json").read_text())
    assert "population" not in metrics
    # the same unseen case as the full evaluation's, to the last bit (but timings)
    for name, m in full["controllers"].items():
        # (the human alone has no tracking error)
        assert metrics["controllers"][name].get("rms_tracking_error") == m.get("rms_tracking_error")
    p = run_exo("evaluate", "--config", SMOKE, "--only", "everything", root=copy)
    assert p.returncode == 2 and "--only: must be unseen or population" in p.stderr
