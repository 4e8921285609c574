"""The newcomer's second hour (issue 39): one's own robot, store and config folder, a C++
build of the export, gc after a day's work; every hint the CLI prints, run as printed, gets
further; nothing is cut with "…" in a pipe.  Through the real CLI, on the smoke config."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, SMOKE, fresh_root, pipeline_copy, run_exo

ROBOT = "robot.masses=[2,3,4]"


def exo(*args, root: Path, env: dict | None = None, cwd: Path = REPO) -> subprocess.CompletedProcess:
    """The CLI with ``COLUMNS`` unset (its output is a pipe, as in a log or CI), run in
    ``cwd`` (whose ./artifacts is the default store a model may be named from)."""
    full = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    full.update(env or {})
    full["EXO_ARTIFACTS"] = str(root)
    return subprocess.run([sys.executable, "-m", "exo_cli", *map(str, args)],
                          cwd=cwd, env=full, capture_output=True, text=True)


def hints(text: str) -> list[list[str]]:
    """Every command an error or warning line proposes (between backticks), as argv."""
    return [shlex.split(c)[1:] for c in re.findall(r"`(exo [^`]+)`", text)]


def parses(argv: list[str], root: Path) -> None:
    """The hinted command line is one the CLI takes (its options and command exist)."""
    p = exo(*argv, "-h", root=root)
    assert p.returncode == 0 and "Usage" in p.stdout, (argv, p.stderr)


def passed_model(text: str) -> str | None:
    m = re.search(r"pass --model (\S+)", text)
    return m.group(1) if m else None


# -- a learned controller on one's own robot and store -------------------------------------


def test_hints_run_as_printed_get_further_to_a_simulation(tmp_path):
    """A fresh store: each hint names the missing piece; run as printed, the next error is
    about the next piece, and then the simulation runs and prints its figure's path."""
    root = fresh_root(tmp_path / "store")
    cmd = ["simulate", "--config", SMOKE, "--controller", "hybrid"]
    p = exo(*cmd, root=root, cwd=tmp_path)  # no ./artifacts there to name a model from
    assert p.returncode == 2 and "dataset.h5" in p.stderr
    (gen,) = hints(p.stderr)
    assert gen[0] == "gen-data"
    parses(gen, root)
    assert exo(*gen, root=root).returncode == 0
    p = exo(*cmd, root=root, cwd=tmp_path)
    assert p.returncode == 2 and "train" in p.stderr and "gen-data" not in p.stderr, p.stderr
    (train,) = hints(p.stderr)
    assert train[0] == "train"
    assert exo(*train, root=root).returncode == 0
    p = exo(*cmd, root=root, cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    figure = re.search(r"^figure: (\S+figure\.png)$", p.stdout, re.M)
    assert figure and Path(figure.group(1)).is_file(), p.stdout


def test_a_changed_robot_uses_the_configs_model_and_every_artifact_says_so(pipeline, tmp_path):
    root = pipeline_copy(pipeline, tmp_path / "store")
    p = exo("simulate", "--config", SMOKE, "--controller", "hybrid", "--set", ROBOT, root=root)
    assert p.returncode == 0, p.stderr
    warnings = [ln for ln in p.stderr.splitlines() if ln.startswith("warning:")]
    assert len(warnings) == 1 and "trained for another plant" in warnings[0], p.stderr
    assert "robot.masses" in warnings[0]
    folder = Path(re.search(r"^artifacts: (\S+)", p.stdout, re.M).group(1))
    summary = json.loads((REPO / folder / "summary.json").read_text())
    assert len(summary["warnings"]) == 1 and "trained for another plant" in summary["warnings"][0]
    assert Path(summary["model"]).is_absolute()

    p = exo("evaluate", "--config", SMOKE, "--set", ROBOT, root=root)
    assert p.returncode == 0, p.stderr
    assert p.stderr.count("trained for another plant") == 1, p.stderr
    assert "recorded squats: 100 %" in p.stdout  # the log's progress reaches the end
    assert "note: evaluation.recorded" in p.stdout  # inherited recorded squats are said
    ev = json.loads(_newest(root / "evaluate", "metrics.json").read_text())
    assert ev["warnings"] and "trained for another plant" in ev["warnings"][0]

    p = exo("report", "--config", SMOKE, "--set", ROBOT, root=root)
    assert p.returncode == 0, p.stderr
    assert "trained for another plant" in p.stderr
    report = _newest(root / "report", "report.md").read_text()
    head = report[:report.index("## ")] if "## " in report else report[:3000]
    assert "Warning:" in head and "trained for another plant" in head


def _newest(stage: Path, name: str) -> Path:
    return max((f / name for f in stage.iterdir() if (f / name).is_file()),
               key=lambda p: p.stat().st_mtime)


def test_another_store_names_the_model_to_pass_and_that_gets_further(pipeline, tmp_path):
    """A new EXO_ARTIFACTS: the model in ./artifacts (the working folder's store) is named,
    never read silently; passed as printed, the simulation runs."""
    from exo.core.errors import ExoError
    from exo.pipeline.load import load_config
    from exo.pipeline.model_search import find_model

    empty = fresh_root(tmp_path / "mine")
    with pytest.raises(ExoError) as e:
        find_model(load_config(SMOKE), root=empty, other=pipeline["root"])
    assert e.value.hint.value == str(pipeline["model"].resolve())
    p = exo("simulate", "--config", SMOKE, "--controller", "hybrid", root=empty)
    assert p.returncode == 2 and p.stderr.count("\n") == 1, p.stderr
    model = passed_model(p.stderr) or str(pipeline["model"])  # ./artifacts may have none
    p = exo("simulate", "--config", SMOKE, "--controller", "hybrid", "--model", model, root=empty)
    assert p.returncode == 0, p.stderr


def test_report_and_export_hints_carry_the_model_and_the_short_evaluation(pipeline, tmp_path):
    root = pipeline_copy(pipeline, tmp_path / "store")
    elsewhere = tmp_path / "models" / "mine"
    shutil.copytree(pipeline["model"], elsewhere)
    p = exo("report", "--config", SMOKE, "--set", "hybrid.kp=0.3", "--model", elsewhere, root=root)
    assert p.returncode == 2
    (ev,) = hints(p.stderr)
    assert ev[0] == "evaluate" and "--model" in ev and str(elsewhere) in ev, p.stderr
    assert ["--set", "hybrid.kp=0.3"] == ev[ev.index("--set"):ev.index("--set") + 2]
    parses(ev, root)

    p = exo("export", "--config", SMOKE, "--set", "hybrid.kp=0.3", "--format", "c", "--verify",
            "--out", tmp_path / "export", root=root)
    assert p.returncode == 2
    (ev,) = hints(p.stderr)
    assert ev[:1] == ["evaluate"] and ev[ev.index("--only") + 1] == "unseen", p.stderr
    assert exo(*ev, root=root).returncode == 0  # the unseen case alone: seconds
    p = exo("export", "--config", SMOKE, "--set", "hybrid.kp=0.3", "--format", "c", "--verify",
            "--out", tmp_path / "export", root=root)
    assert p.returncode == 0, p.stderr
    assert "C replay hybrid" in p.stdout


def test_evaluate_without_a_learned_controller_needs_no_model(tmp_path):
    root = fresh_root(tmp_path / "store")
    p = exo("evaluate", "--config", SMOKE, "--only", "population", "--set",
            "evaluation.population.controllers=[nmpc,nmpc+pi]", root=root)
    assert p.returncode == 0, p.stderr
    metrics = _newest(root / "evaluate", "metrics.json")
    assert json.loads(metrics.read_text())["model"] is None


# -- config files kept elsewhere ------------------------------------------------------------


def test_extends_is_relative_to_the_configs_folder_and_errors_name_file_and_line(tmp_path):
    root = fresh_root(tmp_path / "store")
    mine = tmp_path / "cfg" / "mine.yaml"
    mine.parent.mkdir()
    mine.write_text("# my robot\nname: mine\nextends: paper.yaml\n")
    p = exo("simulate", "--config", mine, root=root)
    assert p.returncode == 2
    line = p.stderr.strip()
    assert line.count("\n") == 0 and f"{mine}, line 3: extends: paper.yaml" in line, line
    assert str(mine.parent / "paper.yaml") in line and "relative to the folder" in line

    rel = os.path.relpath(REPO / "configs" / "smoke.yaml", mine.parent)
    mine.write_text(f"extends: {rel}\nname: mine\nrobot: {{mases: [2, 3, 4]}}\n"
                    "evaluation: {recorded: []}\n")
    p = exo("simulate", "--config", mine, root=root)
    assert p.returncode == 2
    assert p.stderr.strip() == (f"error: {mine.resolve()}: robot.mases: unknown key; did you "
                                "mean robot.masses?"), p.stderr

    from exo.pipeline.load import load_config

    mine.write_text(f"extends: {rel}\nname: mine\nevaluation: {{recorded: []}}\n")
    assert load_config(mine).evaluation.recorded == []
    assert load_config(REPO / "configs" / "smoke.yaml").evaluation.recorded  # inherited else

    p = exo("simulate", "--config", mine.parent, root=root)
    assert p.returncode == 2 and "is a folder, not a config file" in p.stderr


@pytest.mark.parametrize("args, needle", [
    (["--set", "robot.masses=2,3,4"], "robot.masses=[2,3,4]"),
    (["--height", "162"], "simulate.body.height: must be ≤ 2.5 m (got 162"),
    (["--height", "162"], "it is in metres: 1.62"),
    (["--set", "simulate.control_step=2"], "it is in seconds: 0.002"),
    (["--mass", "10"], "must be > 20 kg"),
    (["--set", "nmpc.horizn=3"], "did you mean nmpc.control_horizon or nmpc.prediction_horizon"),
    (["--mass", "58kg"], "see `exo simulate -h`"),
])
def test_errors_say_the_form_the_unit_and_the_nearest_key(args, needle, tmp_path):
    p = exo("simulate", "--config", SMOKE, *args, root=tmp_path)
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr
    for argv in hints(lines[0]):
        parses(argv, tmp_path)


def test_a_model_whose_weights_disagree_is_one_line(pipeline, tmp_path):
    model = tmp_path / "model"
    shutil.copytree(pipeline["model"], model)
    meta = json.loads((model / "model.json").read_text())
    meta["hidden"] = [7, 7]
    (model / "model.json").write_text(json.dumps(meta))
    p = run_exo("simulate", "--config", SMOKE, "--controller", "hybrid", "--model", model,
                root=fresh_root(tmp_path / "store"))
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "network, model.json says" in lines[0] and "{" not in lines[0]


# -- the store after a day's work -----------------------------------------------------------


def test_a_pinned_artifact_and_its_upstreams_survive_gc(pipeline, tmp_path):
    root = pipeline_copy(pipeline, tmp_path / "store")
    p = exo("simulate", "--config", SMOKE, "--controller", "hybrid", "--set", ROBOT, root=root)
    assert p.returncode == 0, p.stderr
    sim = Path(re.search(r"^artifacts: (\S+)", p.stdout, re.M).group(1))
    other = tmp_path / "other.yaml"  # a config that reaches nothing of the smoke pipeline
    other.write_text(f"extends: {REPO / 'configs' / 'paper.yaml'}\nname: other\n")
    assert exo("store", "pin", sim, root=root).returncode == 0
    ls = exo("store", "ls", "--config", other, root=root).stdout
    pinned = {ln.split()[0] for ln in ls.splitlines() if ln.rstrip().endswith("pinned")}
    assert {"simulate", "train", "gen-data"} <= pinned, ls
    for line in ls.splitlines()[2:]:  # every artifact names its config
        assert line.split()[3] != "—", line
    model = Path(json.loads((REPO / sim / "summary.json").read_text())["model"])
    data = pipeline["dataset"].parent
    p = exo("store", "gc", "--config", other, root=root)
    assert p.returncode == 0, p.stderr
    assert (REPO / sim).is_dir() and model.is_dir() and (root / "gen-data" / data.name).is_dir()
    assert not any(f.is_dir() for f in (root / "report").iterdir())  # what no pin keeps goes
    assert exo("store", "verify", root=root).returncode == 0
    assert exo("store", "unpin", sim, root=root).returncode == 0
    exo("store", "gc", "--config", other, root=root)
    assert not (REPO / sim).exists() and not model.exists()


# -- output in a pipe ------------------------------------------------------------------------


def _help_pages() -> list[list[str]]:
    from exo_cli.cli import COMMANDS

    return [[], *([c] for c in COMMANDS), ["store"], ["motion"],
            *(["store", c] for c in ("ls", "verify", "gc", "pin", "keep", "unpin", "du")),
            *(["motion", c] for c in ("show", "import"))]


def test_no_help_line_is_cut_in_a_pipe(tmp_path):
    for page in _help_pages():
        p = exo(*page, "-h", root=tmp_path)
        assert p.returncode == 0, (page, p.stderr)
        assert "…" not in p.stdout, (page, [ln for ln in p.stdout.splitlines() if "…" in ln])
    top = re.sub(r"[\s│]+", " ", exo("-h", root=tmp_path).stdout)
    assert "EXO_ARTIFACTS" in top and "need a trained model" in top
    from exo_cli.cli import app

    for info in app.registered_commands:  # a docstring's line breaks cut `exo -h` mid-sentence
        assert info.help is None or "\n" not in info.help.split("\n\n")[0], info.name


def test_no_table_is_cut_in_a_pipe(pipeline, tmp_path):
    root = pipeline_copy(pipeline, tmp_path / "store")
    for args in (["evaluate", "--config", SMOKE], ["report", "--config", SMOKE],
                 ["store", "du"], ["store", "ls", "--config", SMOKE]):
        p = exo(*args, root=root)
        assert p.returncode == 0, (args, p.stderr)
        assert "…" not in p.stdout, (args, [ln for ln in p.stdout.splitlines() if "…" in ln])
    assert "RMS(T_int" in exo("evaluate", "--config", SMOKE, root=root).stdout


def test_a_terminal_width_in_columns_is_kept():
    from exo_cli.render import output_width

    class Pipe:
        def isatty(self):
            return False

    old = os.environ.pop("COLUMNS", None)
    try:
        assert output_width(Pipe()) is not None and output_width(Pipe()) > 1000
        os.environ["COLUMNS"] = "100"
        assert output_width(Pipe()) is None  # rich reads COLUMNS itself
    finally:
        os.environ.pop("COLUMNS", None)
        if old is not None:
            os.environ["COLUMNS"] = old


# -- motion's coordinate model ----------------------------------------------------------------


def test_motion_takes_coordinates_and_says_so_for_the_old_model_option(tmp_path):
    data = REPO / "tests" / "data" / "opencap_squats1.mot"
    p = exo("motion", "show", data, "--height", "1.75", "--coordinates", "lai_uhlrich",
            root=tmp_path)
    assert p.returncode == 0, p.stderr
    p = exo("motion", "show", data, "--height", "1.75", "--model", "lai_uhlrich", root=tmp_path)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "--coordinates lai_uhlrich" in p.stderr, p.stderr


# -- the exported C in a C++ build ------------------------------------------------------------


def test_the_export_links_into_cpp_and_refuses_a_header_of_another_precision(pipeline, tmp_path):
    if shutil.which("g++") is None or shutil.which("gcc") is None:
        pytest.skip("needs gcc and g++")
    root = pipeline_copy(pipeline, tmp_path / "store")
    out = {}
    for prec in ("float32", "float64"):
        out[prec] = tmp_path / prec
        p = exo("export", "--config", SMOKE, "--format", "c", "--precision", prec, "--out",
                out[prec], root=root)
        assert p.returncode == 0, p.stderr
    h = (out["float32"] / "exo_hybrid.h").read_text()
    assert 'extern "C" {' in h and "#define EXO_PRECISION_FLOAT32 1" in h
    main = tmp_path / "main.cpp"
    main.write_text('#include <cstdio>\n#include "exo_hybrid.h"\nint main() {\n'
                    "  exo_hybrid_state s; exo_real x[EXO_N_IN] = {0}, t[3];\n"
                    "  exo_hybrid_init(&s); x[0] = 1.5707963f; exo_hybrid_step(&s, x, t);\n"
                    '  std::printf("%g %g %g\\n", (double)t[0], (double)t[1], (double)t[2]);\n}\n')
    for prec, d in out.items():
        obj = tmp_path / f"{prec}.o"
        subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Werror", "-c", d / "exo_hybrid.c",
                        "-o", obj], check=True)
        exe = tmp_path / f"main-{prec}"
        subprocess.run(["g++", "-O2", "-Wall", "-Werror", f"-I{d}", main, obj, "-lm", "-o", exe],
                       check=True)
        assert len(subprocess.run([exe], capture_output=True, text=True, check=True)
                   .stdout.split()) == 3
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    shutil.copy(out["float32"] / "exo_hybrid.h", mixed)
    shutil.copy(out["float64"] / "exo_hybrid.c", mixed)
    p = subprocess.run(["gcc", "-std=c99", "-c", mixed / "exo_hybrid.c", "-o", tmp_path / "m.o"],
                       capture_output=True, text=True)
    assert p.returncode != 0 and "another precision" in p.stderr


# -- small things -----------------------------------------------------------------------------


def test_a_certificates_design_is_rounded():
    from exo.report.certify import schedule

    d = schedule(0.01, 1 - 0.999, 100_000).to_dict()
    assert d["delta"] == 0.001 and d["confidence"] == 0.999
    assert schedule(0.1, 1 - 0.9, 100_000).to_dict()["delta"] == 0.1
