"""Shared fixtures.  Compiled kernels are cached under artifacts/test-cache so the ~30 s
C build happens once per machine, not per test run; every other artifact goes to a
per-test temporary folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
KERNEL_CACHE = REPO / "artifacts" / "test-cache"
os.environ.setdefault("EXO_ARTIFACTS", str(KERNEL_CACHE))


@pytest.fixture(scope="session")
def paper_cfg():
    from exo.config import load_config

    return load_config(REPO / "configs" / "paper.yaml")


@pytest.fixture(scope="session")
def smoke_cfg():
    from exo.config import load_config

    return load_config(REPO / "configs" / "smoke.yaml")


@pytest.fixture(scope="session")
def kernels(paper_cfg):
    from exo.kernels import load_kernels

    n = paper_cfg.nmpc
    return load_kernels(paper_cfg.simulation.substeps, n.prediction_horizon, n.control_horizon,
                        "compiled")
