"""Shared fixtures.  Compiled kernels are cached under artifacts/test-cache so the ~30 s
C build happens once per machine, not per test run; every other artifact goes to a
per-test temporary folder."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SMOKE = REPO / "configs" / "smoke.yaml"
KERNEL_CACHE = REPO / "artifacts" / "test-cache"
os.environ.setdefault("EXO_ARTIFACTS", str(KERNEL_CACHE))


def run_exo(*args, root: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    """The real CLI (``python -m exo_cli``) in the repository, output captured; ``root``
    sets the artifacts folder, ``env`` adds variables."""
    # the CLI's width from the test, never from the runner's terminal (pytest-xdist's
    # workers and CI set COLUMNS differently): unset unless ``env`` gives one
    base = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    full = {**base, **(env or {})}
    if root is not None:
        full["EXO_ARTIFACTS"] = str(root)
    return subprocess.run([sys.executable, "-m", "exo_cli", *map(str, args)], cwd=REPO,
                          env=full, capture_output=True, text=True)


def fresh_root(folder: Path) -> Path:
    """An empty artifacts root that shares the suite's compiled kernels."""
    folder.mkdir(parents=True, exist_ok=True)
    shared = Path(os.environ["EXO_ARTIFACTS"]).resolve() / "kernels"
    shared.mkdir(parents=True, exist_ok=True)  # the first test to run may come before any build
    (folder / "kernels").symlink_to(shared)
    return folder


@pytest.fixture
def root(tmp_path):
    """A fresh artifacts root (per test) sharing the compiled kernels."""
    return fresh_root(tmp_path)


@pytest.fixture(scope="session")
def paper_cfg():
    from exo.pipeline.load import load_config

    return load_config(REPO / "configs" / "paper.yaml")


@pytest.fixture(scope="session")
def smoke_cfg():
    from exo.pipeline.load import load_config

    return load_config(REPO / "configs" / "smoke.yaml")


@pytest.fixture(scope="session")
def kernels(paper_cfg):
    from exo.nmpc.kernels import load_kernels

    n = paper_cfg.nmpc
    return load_kernels(paper_cfg.simulation.substeps, n.prediction_horizon, n.control_horizon,
                        "compiled")


@pytest.fixture(scope="session")
def pipeline(tmp_path_factory):
    """The smoke pipeline run once per session through the real CLI (gen-data → train →
    evaluate → report); tests that damage files work on copies."""
    root = fresh_root(tmp_path_factory.mktemp("pipeline"))
    env = {"EXO_ARTIFACTS": str(root)}
    outs = {}
    for stage in ("gen-data", "train", "evaluate", "report"):
        p = run_exo(stage, "--config", SMOKE, root=root)
        assert p.returncode == 0, (stage, p.stderr)
        outs[stage] = p.stdout

    def only(stage):
        return next(f for f in (root / stage).iterdir() if not f.name.startswith("."))

    return {"root": root, "env": env, "evaluate": only("evaluate"), "report": only("report"),
            "model": only("train"), "dataset": only("gen-data") / "dataset.h5", "out": outs}


def pipeline_copy(pipeline: dict, folder: Path) -> Path:
    """An artifacts root holding a copy of the session pipeline's artifacts, for tests that
    add artifacts of their own (the session's root stays as other tests expect it)."""
    import shutil

    root = fresh_root(folder)
    for stage in ("gen-data", "train", "evaluate", "report"):
        shutil.copytree(pipeline["root"] / stage, root / stage)
    return root

