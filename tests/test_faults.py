"""Fault injection: ``kill -9`` at seeded random points of gen-data, train, a DAgger round
and evaluate on the smoke config, then the same command: the result has the content of an
uninterrupted run, every time.

A point is a seeded fraction of the stage's uninterrupted wall time (measured first, in its
own store), so kills land in start-up, in the work and near the end alike; each killed run
is checked to have really been killed (exit by SIGKILL) and to have published nothing."""

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import REPO, SMOKE, fresh_root

POINTS = 2  # kill points per stage (seeded); each costs a killed and a resumed run
SEED = 20261215

ROUND = ["dagger.rounds=1", "dagger.sampling.runs=3", "dagger.sampling.cycle_times=[1.0,1.2]",
         "dagger.epochs=4", "dagger.evaluate_rounds=false"]
STAGES = {
    # stage: (extra --set overrides, what the result's content is)
    "gen-data": (["dataset.cycle_times=[1.5,2.0,2.5,3.0]"], "dataset"),
    "train": (["dnn.epochs=30", "dnn.checkpoint_every=3"], "model"),
    "dagger": (ROUND, "dagger"),
    "evaluate": ([], "evaluation"),
}


def _command(stage: str) -> list[str]:
    sets = [a for o in STAGES[stage][0] for a in ("--set", o)]
    workers = [] if stage == "train" else ["--workers", "1"]
    return [sys.executable, "-m", "exo_cli", stage, "--config", str(SMOKE), *workers, *sets]


def _published(root: Path, stage: str) -> Path | None:
    folder = root / ("dagger" if stage == "dagger" else stage)
    done = [f for f in folder.glob("*") if not f.name.startswith(".") and
            not f.name.endswith(".partial") and (f / "manifest.json").is_file()]
    return done[0] if done else None


def _series_hash(path: Path) -> str:
    """Every dataset of an HDF5 file but the wall-clock timings."""
    h = hashlib.sha256()
    with h5py.File(path) as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and not name.endswith(("solver_time", "step_time")):
                h.update(name.encode() + np.ascontiguousarray(obj[()]).tobytes())
        f.visititems(visit)
    return h.hexdigest()


def _content(root: Path, stage: str) -> str:
    """What the stage computed, without its timings."""
    folder = _published(root, stage)
    manifest = json.loads((folder / "manifest.json").read_text())
    if stage == "gen-data":
        return manifest["content_hash"]
    if stage == "train":
        return manifest["files"]["model.pt"]["blake2b-128"]
    if stage == "dagger":
        # each round's model weights (its model.json names the store's paths, so the
        # model hash depends on where the store is; the weights do not)
        rounds = json.loads((folder / "summary.json").read_text())["rounds"]
        return json.dumps([json.loads((Path(r["model"]) / "manifest.json").read_text())
                           ["files"]["model.pt"]["blake2b-128"] for r in rounds[1:]])
    pop = json.loads((folder / "metrics.json").read_text())["population"]
    return _series_hash(folder / "results.h5") + hashlib.sha256(
        json.dumps(pop, sort_keys=True).encode()).hexdigest()


def _prepare(root: Path, pipeline: dict, stage: str) -> None:
    """The upstream artifacts a stage needs, copied from the session's smoke pipeline."""
    need = {"gen-data": [], "train": ["gen-data"], "dagger": ["gen-data", "train"],
            "evaluate": ["gen-data", "train"]}[stage]
    src = {"gen-data": pipeline["dataset"].parent, "train": pipeline["model"]}
    for up in need:
        shutil.copytree(src[up], root / up / src[up].name)


def _run(root: Path, stage: str, kill_after: float | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "EXO_ARTIFACTS": str(root)}
    proc = subprocess.Popen(_command(stage), cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    if kill_after is not None:
        time.sleep(kill_after)
        proc.send_signal(signal.SIGKILL)
    out, err = proc.communicate(timeout=900)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.mark.parametrize("stage", list(STAGES))
def test_kill_9_at_seeded_points_then_the_same_command_gives_the_uninterrupted_content(
        stage, pipeline, tmp_path):
    reference = fresh_root(tmp_path / "reference")
    _prepare(reference, pipeline, stage)
    t0 = time.perf_counter()
    p = _run(reference, stage)
    wall = time.perf_counter() - t0
    assert p.returncode == 0, p.stderr
    expected = _content(reference, stage)
    rng = np.random.default_rng([SEED, list(STAGES).index(stage)])
    for point, frac in enumerate(rng.uniform(0.2, 0.85, POINTS)):
        # on a loaded machine the reference's wall time can overstate this run's: when the
        # command had published (or even exited) before the kill landed, the point missed
        # the work; try again earlier (the point stays random)
        for attempt in range(4):
            root = fresh_root(tmp_path / f"point-{point}-{attempt}")
            _prepare(root, pipeline, stage)
            killed = _run(root, stage, kill_after=frac * wall / 2 ** attempt)
            if killed.returncode != 0 and _published(root, stage) is None:
                break
        assert killed.returncode == -signal.SIGKILL, (stage, frac, killed.stdout[-500:])
        assert _published(root, stage) is None  # nothing looks finished
        resumed = _run(root, stage)
        assert resumed.returncode == 0, resumed.stderr
        assert _content(root, stage) == expected, (stage, point, frac)
