"""The README and docs/ against the code: command lines, config keys, links, size."""

from __future__ import annotations

import pytest
from doccheck import REPO, check_command, key_exists, problems

DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
README_LIMIT = 15_000


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_command_key_link_and_file_in_the_docs_is_real(doc):
    assert problems(doc) == []


def test_the_readme_is_short():
    n = len((REPO / "README.md").read_text())
    assert n <= README_LIMIT, f"README.md is {n:,} characters, the limit {README_LIMIT:,}"


def test_the_checks_catch_what_they_are_for(tmp_path):
    # each planted error is found; the same text fixed passes
    doc = tmp_path / "planted.md"
    (tmp_path / "there.md").write_text("x")
    planted = ("Run `exo gen-data --workerz 2` and set `dnn.epochz`, see [it](missing.md).\n"
               "```bash\nexo evaluate --config configs/paper.yaml --set nmpc.du_maks=4\n```\n"
               "Usage: `exo certify [--epsilon EPS] [--bogus-flag]`; file `exo/nope.py`.")
    found = problems(doc, planted)
    assert any("--workerz" in p for p in found), found
    assert any("unknown config key dnn.epochz" in p for p in found), found
    assert any("unknown config key nmpc.du_maks" in p for p in found), found
    assert any("link missing.md" in p for p in found), found
    assert any("--bogus-flag" in p for p in found), found
    assert any("file exo/nope.py" in p for p in found), found
    fixed = ("Run `exo gen-data --workers 2` and set `dnn.epochs`, see [it](there.md).\n"
             "```bash\nexo evaluate --config configs/paper.yaml --set nmpc.du_max=4\n```\n"
             "Usage: `exo certify [--epsilon EPS] [--max-runs N]`; file `exo/report/certify.py`.")
    assert problems(doc, fixed) == []


def test_the_parser_check_is_the_real_cli():
    assert check_command("exo simulate --controller hybrid --mass 63 --height 1.68") is None
    assert check_command("exo simulate --mass sixty") is not None  # a float option
    assert check_command("exo frobnicate") is not None
    assert check_command("exo store ls") is None or "store" in check_command("exo store ls")
    assert key_exists("evaluation.population.error_bounds")
    assert key_exists("disturbance.terms")
    assert not key_exists("evaluation.population.error_bound")


def test_make_docs_writes_the_results_from_the_artifacts(pipeline, tmp_path, monkeypatch):
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("make_results", REPO / "docs" / "make_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setenv("EXO_ARTIFACTS", str(pipeline["root"]))
    results, readme = tmp_path / "results.md", tmp_path / "README.md"
    results.write_text("a\n<!-- results:smoke:start -->\nSTALE-TEXT\n<!-- results:smoke:end -->\nb\n")
    readme.write_text("x\n<!-- results:start -->\nSTALE-TEXT\n<!-- results:end -->\ny\n")
    assert mod.main([str(REPO / "configs" / "smoke.yaml")], results, readme) == 0
    text, rtext = results.read_text(), readme.read_text()
    assert "STALE-TEXT" not in text + rtext
    assert text.startswith("a\n") and rtext.endswith("y\n")
    metrics = json.loads((pipeline["evaluate"] / "metrics.json").read_text())
    red = metrics["controllers"]["hybrid"]["human_torque_reduction_pct"]
    # the numbers are the artifacts', with the command that made them and where
    assert " / ".join(f"{x:.1f}" for x in red) in rtext
    assert "written by `make docs` at commit" in rtext and metrics["cpu"] in rtext
    assert "| goal | measured | met |" in rtext
