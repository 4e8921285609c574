"""Config validation and the CLI as a user meets them (through a real subprocess)."""

import json
import os
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import REPO
from conftest import run_exo as exo

from exo.core.errors import ConfigError
from exo.pipeline.load import load_config


def test_paper_config_holds_the_spec_numbers(paper_cfg):
    c = paper_cfg
    assert (c.nmpc.prediction_horizon, c.nmpc.control_horizon, c.nmpc.du_max) == (3, 3, 5.0)
    assert c.nmpc.r1_diag == (1, 1, 1, 0.05, 0.05, 0.05) and c.nmpc.r2 == 1e-5
    # C1, C2: 0.8 × the paper's, r2 the paper's at 2 ms (docs/SPEC.md, one expert at every step)
    assert np.allclose(c.nmpc.c1, 0.8 * np.array([0.05, 0.05, 0.1]))
    assert np.allclose(c.nmpc.c2, 0.8 * np.array([0.01, 0.01, 0.03]))
    assert c.nmpc.reference_step == 0.002 and c.nmpc.disturbance_observer is not None
    assert (c.hybrid.kp, c.hybrid.ki) == (0.2, 0.13)
    assert len(c.dataset.bodies) == 9 and c.dataset.cycle_times == [1.5, 2, 2.5, 3, 4, 5]
    assert (c.evaluation.body.mass, c.evaluation.body.height, c.evaluation.cycle_time) == (80, 1.9, 1.75)
    assert c.simulate.control_step == 0.002 and c.robot.masses == (2.5, 3.5, 5.0)
    assert c.dnn.hidden == [50, 50, 50] and c.dnn.epochs == 275


def test_every_config_file_validates():
    for path in (REPO / "configs").glob("*.yaml"):
        load_config(path)


def test_overrides_and_errors_name_the_dotted_field():
    cfg = load_config(REPO / "configs/paper.yaml", ["nmpc.du_max=4", "straps.damping=[1,2,3]"])
    assert cfg.nmpc.du_max == 4 and cfg.straps.damping == (1, 2, 3)
    with pytest.raises(ConfigError) as e:
        load_config(REPO / "configs/paper.yaml",
                    ["nmpc.horizon=5", "simulate.body.mass=-3", "nmpc.control_horizon=4"])
    lines = e.value.lines()
    assert any(line.startswith("nmpc.horizon: unknown key") for line in lines)
    assert any(line.startswith("simulate.body.mass:") for line in lines)
    with pytest.raises(ConfigError, match="control_horizon"):
        load_config(REPO / "configs/paper.yaml", ["nmpc.control_horizon=4"])


@pytest.mark.parametrize("args, needle", [
    (["simulate", "--set", "nmpc.bogus=1"], "nmpc.bogus: unknown key"),
    (["simulate", "--mass", "-70"], "simulate.body.mass"),
    (["simulate", "--config", "configs/missing.yaml"], "configs/missing.yaml: config file not found"),
])
def test_bad_input_gives_one_line_and_no_traceback(args, needle):
    p = exo(*args)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr
    assert "Traceback" not in p.stderr + p.stdout


def test_simulate_end_to_end_through_the_cli(tmp_path):
    """Smoke config through the real CLI: HDF5 series, figure and summary; the second
    call reuses the artifact."""
    env = {"EXO_ARTIFACTS": str(tmp_path)}
    # share the compiled kernels with the rest of the suite (a 30 s build otherwise)
    (tmp_path / "kernels").symlink_to(Path(os.environ["EXO_ARTIFACTS"]).resolve() / "kernels")
    p = exo("simulate", "--config", "configs/smoke.yaml", "--cycle-time", "1.0", env=env)
    assert p.returncode == 0, p.stderr
    folder = next(tmp_path.glob("simulate/[!.]*"))
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["outcome"] == "ok" and summary["solver_failures"] == 0
    assert (folder / "figure.png").stat().st_size > 10_000
    with h5py.File(folder / "run.h5") as f:
        assert f["robot/T_int"].shape == (500, 3) and f["alone/T_H"].shape == (500, 3)
        assert json.loads(f.attrs["config"])["simulate"]["cycle_time"] == 1.0
    mtime = (folder / "summary.json").stat().st_mtime
    assert exo("simulate", "--config", "configs/smoke.yaml", "--cycle-time", "1.0", env=env).returncode == 0
    assert (folder / "summary.json").stat().st_mtime == mtime
    p = exo("simulate", "--config", "configs/smoke.yaml", "--controller", "none",
            "--cycle-time", "1.0", env=env)
    assert p.returncode == 0 and "none" in p.stdout


def test_each_stage_key_moves_only_with_the_fields_it_reads(tmp_path, paper_cfg):
    """A stage's cache key is made from the config fields it reads: the
    control step of ``exo simulate`` or the network's epochs must not invalidate a
    dataset, and every field a stage does read must."""
    from exo.pipeline.keys import certify_key, data_key, evaluate_key, train_key
    from exo.pipeline.load import apply_overrides, resolved_dict, validate
    from exo.pipeline.stage_graph import SIMULATE

    model = tmp_path / "model"
    model.mkdir()
    for name in ("model.json", "model.pt"):
        (model / name).write_bytes(b"x")

    def keys(*overrides):
        cfg = validate(apply_overrides(resolved_dict(paper_cfg), list(overrides)))
        return {"data": data_key(cfg), "train": train_key(cfg, "h"),
                "evaluate": evaluate_key(cfg, model),
                "simulate": SIMULATE.key(cfg), "certify": certify_key(cfg, "m", "fixed")}

    base = keys()
    everywhere = {"data", "evaluate", "simulate", "certify"}
    for override, moved in [
        ("simulate.control_step=0.004", {"simulate"}),
        ("dnn.epochs=10", {"train"}),
        ("dnn.threads=1", set()),
        ("nmpc.solver=interpreted", set()),
        ("checks.max_loop_growth_rate=5", set()),
        ("report.goals_expected=false", set()),
        ("evaluation.control_step=0.004", {"evaluate", "certify"}),
        ("hybrid.kp=0.3", {"evaluate", "simulate", "certify"}),  # simulate runs the hybrid too
        ("certify.epsilon=0.02", {"certify"}),
        ("dataset.seed=3", {"data"}),
        ("straps.damping=[150,100,100]", everywhere),
        ("trajectories.plausibility.hip_min_deg=-170", everywhere),
    ]:
        got = keys(override)
        changed = {k for k in base if got[k] != base[k]}
        assert changed == moved, override


def test_implausible_trajectory_limits_are_a_config_error():
    with pytest.raises(ConfigError, match=r"trajectories\.plausibility"):
        load_config(REPO / "configs" / "smoke.yaml",
                    ["trajectories.plausibility.hip_max_deg=-150"])


def test_errors_are_worded_by_the_cli_with_the_users_own_options():
    """The library names an argument and a next step in its own terms (exo.core.errors); the
    CLI shows the option and a command line with this command's --config and --set, quoted
    for a shell."""
    from exo.core.errors import ExoError, Hint
    from exo_cli.errors import error_lines

    sets = ["dnn.epochs=3", "evaluation.population.bmi=[18,35]"]
    user = "--config my.yaml --set dnn.epochs=3 --set 'evaluation.population.bmi=[18,35]'"
    exc = ExoError("m/model.pt: empty", hint=Hint("train", force=True, instead="model"))
    assert str(exc) == "m/model.pt: empty; rerun the train stage with force or pass another model"
    assert error_lines(exc, "my.yaml", sets) == [
        f"m/model.pt: empty; rebuild it with `exo train {user} --force` or pass another --model"]
    assert error_lines(ExoError("d.h5: missing", hint=Hint("gen-data")), "my.yaml", []) == [
        "d.h5: missing; run `exo gen-data --config my.yaml` first"]
    exc = ExoError("workers: must be at least 1 (got 0)", argument="workers")
    assert error_lines(exc, "my.yaml", []) == ["--workers: must be at least 1 (got 0)"]
    with pytest.raises(ConfigError) as e:
        load_config(REPO / "configs/paper.yaml", ["nmpc.du_max"])
    assert e.value.lines() == ["override 'nmpc.du_max': expected KEY=VALUE, e.g. nmpc.du_max=4"]
    assert error_lines(e.value, "x.yaml", []) == [
        "--set 'nmpc.du_max': expected KEY=VALUE, e.g. nmpc.du_max=4"]


def test_names_are_listed_once_and_the_schema_takes_them():
    """Controllers come from the registry (exo.config.registry, one module of exo.control each)
    and input sets from exo.config.names: the schema's allowed values, the labels and the
    network's tuples are them."""
    import typing

    from exo.config import names, registry
    from exo.config.schema import Case, Certify, Dagger, Dnn, Evaluation, Population
    from exo.net import network

    assert names.CONTROLLERS == registry.names() and names.LEARNED == registry.names(learned=True)
    assert names.CONTROLLERS[:5] == ("nmpc", "nmpc+pi", "pi", "nmpc-dnn", "hybrid")
    assert network.INPUT_SETS is names.INPUT_SETS
    assert typing.get_args(Dnn.model_fields["inputs"].annotation) == tuple(names.INPUT_SETS)
    for model, field in ((Population, "controllers"), (Certify, "controllers")):
        item = typing.get_args(model.model_fields[field].annotation)
        while len(item) == 1 or not isinstance(item[0], str):  # list[...], Annotated[...]
            item = typing.get_args(item[0])
        assert item == names.CONTROLLERS, field
    ev = typing.get_args(typing.get_args(Evaluation.model_fields["controllers"].annotation)[0])[0]
    assert typing.get_args(ev) == names.CONTROLLERS
    assert typing.get_args(Case.model_fields["controller"].annotation) == ("none", *names.CONTROLLERS)
    assert typing.get_args(Dagger.model_fields["controller"].annotation) == names.LEARNED
    assert set(names.CONTROLLER_LABELS) == {*names.CONTROLLERS, "none"}
    assert Population().controllers == list(names.EVALUATED)


def test_a_missing_upstream_hint_repeats_the_users_own_options(root):
    """After a --set run, the command the error proposes carries the same --set, so pasting
    it builds the artifact this very command looks for."""
    from conftest import run_exo

    p = run_exo("train", "--config", REPO / "configs" / "smoke.yaml", "--set", "dnn.epochs=3",
                "--set", "dataset.cycles_per_run=2", root=root)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    assert "run `exo gen-data --config" in p.stderr
    assert "--set dnn.epochs=3 --set dataset.cycles_per_run=2` first" in p.stderr
