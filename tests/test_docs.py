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
             "Usage: `exo certify [--epsilon EPS] [--max-runs N]`; file `exo/certify.py`.")
    assert problems(doc, fixed) == []


def test_the_parser_check_is_the_real_cli():
    assert check_command("exo simulate --controller hybrid --mass 63 --height 1.68") is None
    assert check_command("exo simulate --mass sixty") is not None  # a float option
    assert check_command("exo frobnicate") is not None
    assert check_command("exo store ls") is None or "store" in check_command("exo store ls")
    assert key_exists("evaluation.population.error_bounds")
    assert key_exists("disturbance.terms")
    assert not key_exists("evaluation.population.error_bound")
