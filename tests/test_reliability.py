"""Damaged files, bad values and read-only folders: one ``error:`` line naming the file or
field, exit 2, nothing on disk changed; a damaged cached artifact is noticed and rebuilt."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import h5py
import pytest
from conftest import SMOKE, fresh_root, run_exo


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and "kernels" not in p.parts}


def one_error_line(p, *needles) -> str:
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert p.returncode == 2, (p.returncode, p.stdout[-500:], p.stderr[-2000:])
    assert len(errors) == 1 and "Traceback" not in p.stderr, p.stderr
    for n in needles:
        assert n in errors[0], (n, errors[0])
    return errors[0]


@pytest.fixture
def model_copy(pipeline, tmp_path):
    dst = tmp_path / "model"
    shutil.copytree(pipeline["model"], dst)
    return dst


@pytest.mark.parametrize("damage,needle", [
    (lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), "not a readable torch checkpoint"),
    (lambda p: p.write_bytes(b""), "empty"),
    (lambda p: p.write_bytes(os.urandom(4096)), "not a readable torch checkpoint"),
])
def test_damaged_model_pt(pipeline, model_copy, damage, needle):
    damage(model_copy / "model.pt")
    before = snapshot(pipeline["root"])
    p = run_exo("evaluate", "--config", SMOKE, "--model", model_copy, env=pipeline["env"])
    # the hint names the config this command was given
    one_error_line(p, "model.pt", needle, f"exo train --config {SMOKE} --force")
    assert snapshot(pipeline["root"]) == before


@pytest.mark.parametrize("edit,needle", [
    (lambda s: s[: len(s) // 2], "not valid JSON"),
    (lambda s: json.dumps({**json.loads(s), "output_scaler": {"lo": [0, 0], "hi": [1, 1]}}),
     "output_scaler must hold lo and hi lists of 3"),
    (lambda s: json.dumps({k: v for k, v in json.loads(s).items() if k != "hidden"}), "missing hidden"),
])
def test_damaged_model_json(pipeline, model_copy, edit, needle):
    path = model_copy / "model.json"
    path.write_text(edit(path.read_text()))
    p = run_exo("evaluate", "--config", SMOKE, "--model", model_copy, env=pipeline["env"])
    one_error_line(p, "model.json", needle)


def test_dataset_corrupted_in_the_middle(pipeline, tmp_path):
    ds = tmp_path / "dataset.h5"
    data = bytearray(pipeline["dataset"].read_bytes())
    mid = len(data) // 2
    data[mid:mid + 4096] = os.urandom(4096)
    ds.write_bytes(bytes(data))
    root = fresh_root(tmp_path / "art")
    p = run_exo("train", "--config", SMOKE, "--dataset", ds, "--force", root=root)
    one_error_line(p, str(ds), "damaged", "exo gen-data")
    # no artifact, no work folder (the store's own dot files, a lock, may be there)
    assert not any(p for p in (root / "train").glob("*") if not p.name.startswith("."))


def test_cache_hit_verifies_the_files_and_rebuilds_damage(pipeline, tmp_path):
    root = fresh_root(tmp_path / "art")
    shutil.copytree(pipeline["dataset"].parent, root / "gen-data" / pipeline["dataset"].parent.name)
    p = run_exo("gen-data", "--config", SMOKE, root=root)
    assert p.returncode == 0 and "cached" in p.stdout, p.stderr
    ds = root / "gen-data" / pipeline["dataset"].parent.name / "dataset.h5"
    ds.write_bytes(ds.read_bytes()[:1000])
    p = run_exo("gen-data", "--config", SMOKE, root=root)
    assert p.returncode == 0, p.stderr
    assert "damaged" in p.stderr and "dataset.h5" in p.stderr and "rebuilt" in p.stderr
    with h5py.File(ds) as a, h5py.File(pipeline["dataset"]) as b:  # the same content again
        assert a.attrs["content_hash"] == b.attrs["content_hash"]
    m = json.loads((ds.parent / "manifest.json").read_text())
    assert m["files"]["dataset.h5"]["size"] == ds.stat().st_size


@pytest.mark.parametrize("sets,needle", [
    (["nmpc.du_max=.inf"], "nmpc.du_max: must be a finite number"),
    (["hybrid.kp=.nan"], "hybrid.kp: must be a finite number"),
    (["straps.damping=[1,2]"], "straps.damping: expected 3 values, one per joint (got 2"),
])
def test_bad_values_name_the_field(sets, needle, root):
    args = [a for s in sets for a in ("--set", s)]
    p = run_exo("gen-data", "--config", SMOKE, *args, root=root)
    one_error_line(p, needle)
    assert not (root / "gen-data").exists()


def test_empty_config_and_zero_workers(tmp_path, root):
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    one_error_line(run_exo("gen-data", "--config", empty, root=root), "empty.yaml", "empty")
    one_error_line(run_exo("gen-data", "--config", SMOKE, "--workers", "0", root=root),
                   "--workers", "at least 1")
    assert not (root / "gen-data").exists()


def test_read_only_artifacts(pipeline, tmp_path):
    """A folder no one can write (root ignores permission bits, so /proc stands in):
    report and simulate say so in one line."""
    if os.geteuid() == 0:
        locked = Path("/proc/exo-no-such-dir")
    else:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
    p = run_exo("simulate", "--config", SMOKE, "--cycle-time", "0.5", root=locked / "art")
    one_error_line(p, "cannot")
    p = run_exo("report", "--config", SMOKE, root=locked / "art")
    one_error_line(p)


def test_force_after_ctrl_c_keeps_the_finished_rollouts(root):
    """Ctrl-C (here: the progress callback raising KeyboardInterrupt after 4 rollouts),
    then the same command with --force: the 4 finished rollouts are reused, not redone,
    and the result is the same dataset as an uninterrupted run."""
    from exo.core.progress import Silent
    from exo.pipeline.load import load_config
    from stages import gen_data

    cfg = load_config(SMOKE)

    class StopAfterFour(Silent):
        def advance(self, done, **figures):
            if done >= 4:
                raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        gen_data.run(cfg, workers=1, root=root, progress=StopAfterFour())
    _, m = gen_data.run(cfg, workers=1, root=root, force=True)
    assert m["resumed_runs"] == 4 and m["runs"] == 12
    _, fresh = gen_data.run(cfg, workers=1, root=fresh_root(root / "other"), force=True)
    assert fresh["resumed_runs"] == 0 and fresh["content_hash"] == m["content_hash"]


@pytest.mark.parametrize("args,needle", [
    (["gen-data", "--bogus"], "No such option: --bogus"),
    (["frobnicate"], "No such command"),
    (["train", "--config"], "requires an argument"),
])
def test_usage_errors_are_one_line_too(args, needle):
    one_error_line(run_exo(*args), needle)
