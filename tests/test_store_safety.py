"""The store under contention and a full disk: one process builds an artifact at a time, a
killed holder never blocks, ENOSPC and a short disk are one line with nothing lost."""

import errno
import json
import subprocess
import sys
import time

import pytest
from conftest import REPO, SMOKE, run_exo

from exo.core.artifacts import check_cached, is_locked
from exo.core.errors import ExoError
from exo.core.progress import Silent
from exo.pipeline.load import load_config
from exo.pipeline.stage import StageSpec

HOLD = """
import sys, time
from pathlib import Path
from exo.pipeline.stage import StageSpec
with StageSpec("any").open("k", Path(sys.argv[1])) as stage:
    print("held", flush=True)
    time.sleep(float(sys.argv[2]))
    if sys.argv[3] == "publish":
        stage.publish(lambda tmp: (tmp / "out.txt").write_text("payload") and {})
"""


def _holder(root, seconds, publish=False):
    """A process holding artifact ``any/k``'s lock for ``seconds``, then publishing it if
    asked (it says when it has the lock)."""
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(root), str(seconds),
                          "publish" if publish else "no"], cwd=REPO, stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().strip() == "held"
    return p


class Notes(Silent):
    def __init__(self):
        self.notes = []

    def note(self, message):
        self.notes.append(message)


def _write(tmp):
    (tmp / "out.txt").write_text("payload")
    return {}


def test_a_held_artifact_waits_for_its_holder_and_then_finds_its_result(tmp_path):
    """The holder publishes while we wait: entering after it sees the artifact cached."""
    spec = StageSpec("any")
    holder = _holder(tmp_path, 1.0, publish=True)
    notes = Notes()
    t0 = time.perf_counter()
    with spec.open("k", tmp_path, progress=notes) as stage:
        waited = time.perf_counter() - t0
        assert stage.cached() is not None  # what the other process published while we waited
    holder.wait()
    assert waited > 0.5 and len(notes.notes) == 1 and "another process" in notes.notes[0]


def test_a_killed_holder_never_blocks(tmp_path):
    """kill -9 of the process holding the lock: the kernel drops an fcntl lock with its
    holder, so the next process takes it at once."""
    spec = StageSpec("any")
    folder = spec.folder("k", tmp_path)
    holder = _holder(tmp_path, 60)
    assert is_locked(folder)
    holder.kill()
    holder.wait()
    assert not is_locked(folder)
    t0 = time.perf_counter()
    with spec.open("k", tmp_path) as stage:
        stage.publish(_write)
    assert time.perf_counter() - t0 < 5 and check_cached(folder).manifest is not None


def test_two_concurrent_gen_data_runs_one_computes_one_finds_it_cached(root):
    """The same command in two terminals, the second started while the first is rolling
    out: both succeed, the second says it waits for the first and then reports the first's
    artifact as cached; the store holds one intact artifact."""
    import os

    args = [sys.executable, "-m", "exo_cli", "gen-data", "--config", str(SMOKE), "--workers", "1",
            "--set", "dataset.cycle_times=[2,3,4,5,6,7,8,9]", "--set", "dataset.control_steps=[0.002]"]
    # 48 long rollouts at 2 ms: seconds of work for one worker (short ones finish before the
    # second command starts now that a rollout is compiled)
    env = {**os.environ, "EXO_ARTIFACTS": str(root)}
    first = subprocess.Popen(args, cwd=REPO, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not any(root.glob("gen-data/*.partial/runs/*.npz")):
        assert time.time() < deadline and first.poll() is None, "the first run never started"
        time.sleep(0.05)
    second = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True)
    out1, err1 = first.communicate(timeout=600)
    assert first.returncode == 0, err1
    assert second.returncode == 0, second.stderr
    assert "cached:" not in out1 and "another process is building" not in out1
    assert "another process is building" in second.stdout and "cached:" in second.stdout
    folders = [f for f in (root / "gen-data").iterdir() if not f.name.startswith(".")]
    assert len(folders) == 1 and check_cached(folders[0]).manifest is not None


def test_enospc_mid_run_is_one_line_keeps_the_finished_rollouts_and_the_published(root,
                                                                                 monkeypatch):
    """The disk fills up at the fifth shard: one error line, the four finished rollouts kept
    for the next run, and an artifact published before untouched."""
    from exo.learn import rollouts
    from stages import gen_data

    cfg = load_config(SMOKE)
    other = load_config(SMOKE, ["dataset.seed=7"])
    published, _ = gen_data.run(other, workers=1, root=root)
    before = (published / "dataset.h5").read_bytes()
    real, calls = rollouts._save_shard, []

    def full_disk(work, run_id, data):
        calls.append(run_id)
        if len(calls) > 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        real(work, run_id, data)

    monkeypatch.setattr(rollouts, "_save_shard", full_disk)
    with pytest.raises(ExoError) as exc:
        gen_data.run(cfg, workers=1, root=root)
    msg = str(exc.value)
    assert "\n" not in msg and "no space left" in msg and ".partial" in msg
    monkeypatch.setattr(rollouts, "_save_shard", real)
    _, m = gen_data.run(cfg, workers=1, root=root)
    assert m["resumed_runs"] == 4
    assert (published / "dataset.h5").read_bytes() == before


def test_enospc_through_the_cli_is_one_error_line_and_exit_2(root, monkeypatch):
    """The same through the command (in this process, so the write can fail on cue)."""
    from typer.testing import CliRunner

    from exo.learn import rollouts
    from exo_cli.cli import app

    def full_disk(work, run_id, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setenv("EXO_ARTIFACTS", str(root))
    monkeypatch.setattr(rollouts, "_save_shard", full_disk)
    result = CliRunner().invoke(app, ["gen-data", "--config", str(SMOKE), "--workers", "1"])
    errors = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert result.exit_code == 2 and len(errors) == 1 and "no space left" in errors[0], result.output


def test_a_plan_larger_than_the_free_space_is_refused_before_any_work(root, monkeypatch):
    """A fake free-space figure below the plan's estimate: one line naming the folder and
    both figures, and no rollout started (no work folder)."""
    from exo.core import artifacts
    from stages import gen_data

    monkeypatch.setattr(artifacts, "free_bytes", lambda folder: 1_000_000)
    with pytest.raises(ExoError) as exc:
        gen_data.run(load_config(SMOKE), workers=1, root=root)
    msg = str(exc.value)
    assert "\n" not in msg and str(root / "gen-data") in msg and "1 MB free" in msg
    assert "needs about" in msg
    assert not any((root / "gen-data").glob("*.partial/runs/*"))


def test_the_space_estimate_covers_what_gen_data_writes(root):
    """The estimate (uncompressed shards + dataset) bounds the real use: the smoke plan's
    finished shards and dataset together take less than it."""
    from exo.data.dataset import SAMPLE_BYTES
    from exo.data.plan import plan

    cfg = load_config(SMOKE)
    samples = sum(s.n_samples for s in plan(cfg))
    p = run_exo("gen-data", "--config", SMOKE, "--workers", "2", root=root)
    assert p.returncode == 0, p.stderr
    folder = next(f for f in (root / "gen-data").iterdir() if not f.name.startswith("."))
    used = (folder / "dataset.h5").stat().st_size
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["samples"] == samples
    assert used <= SAMPLE_BYTES * samples


def test_a_read_only_store_still_serves_its_cached_artifacts(tmp_path, monkeypatch):
    """A store this process cannot write (a cluster's shared read-only copy): a cached
    artifact is found without the lock; a build is refused in one line at begin()."""
    from exo.core import artifacts

    spec = StageSpec("any")
    with spec.open("k", tmp_path) as stage:
        stage.publish(_write)

    def read_only(folder):
        raise ExoError(f"{folder}: cannot write the output folder (Read-only file system)")

    monkeypatch.setattr(artifacts, "ensure_writable", read_only)
    monkeypatch.setattr("exo.pipeline.stage.ensure_writable", read_only)
    with spec.open("k", tmp_path) as stage:
        assert stage.cached() is not None
    with spec.open("other", tmp_path) as stage, pytest.raises(ExoError, match="Read-only"):
        stage.begin()
