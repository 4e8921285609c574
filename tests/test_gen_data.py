"""`exo gen-data` on the smoke config: layout, resume after kill -9, Dask, cache, errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import REPO, SMOKE
from conftest import run_exo as exo

from exo.data.dataset import dataset_content_hash
from exo.data.plan import plan
from exo.pipeline.keys import data_key
from exo.pipeline.load import load_config
from stages import gen_data

# 4 cycle times × 12 = 48 short rollouts: long enough to be killed midway
LONGER = ["dataset.cycle_times=[1.5,2.0,2.5,3.0]"]


def test_smoke_end_to_end_layout_matches_the_plan(root):
    p = exo("gen-data", "--config", str(SMOKE), "--workers", "2", root=root)
    assert p.returncode == 0, p.stderr
    assert "12 rollouts" in p.stdout
    cfg = load_config(SMOKE)
    specs = plan(cfg)
    folder = root / "gen-data" / data_key(cfg)
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["runs"] == len(specs) == 12
    assert manifest["samples"] == sum(s.n_samples for s in specs)
    with h5py.File(folder / "dataset.h5") as f:
        n = manifest["samples"]
        for name in ("theta_r", "dtheta_r", "T_int", "T_intd", "T_R", "T_R_prev"):
            assert f["samples"][name].shape == (n, 3) and f["samples"][name].dtype == np.float32
            assert f["samples"][name].compression == "gzip"
        runs = {k: v[()] for k, v in f["runs"].items()}
        assert list(runs["run_id"]) == list(range(12))
        assert list(runs["n_samples"]) == [s.n_samples for s in specs]
        run_id = f["samples/run_id"][()]
        for s, start in zip(specs, runs["start"], strict=True):
            assert np.all(run_id[start:start + s.n_samples] == s.run_id)
        # T_R_prev is the previous row's T_R within a run, zero at its start
        T_R, prev = f["samples/T_R"][()], f["samples/T_R_prev"][()]
        np.testing.assert_array_equal(prev[1:750], T_R[0:749])
        assert np.all(prev[0] == 0)
        assert json.loads(f.attrs["config"])["name"] == "smoke"
    assert dataset_content_hash(folder / "dataset.h5") == manifest["content_hash"]


def test_kill_midway_then_resume_gives_the_uninterrupted_content(root, tmp_path_factory):
    args = ["gen-data", "--config", str(SMOKE), "--workers", "1"]
    for o in LONGER:
        args += ["--set", o]
    cfg = load_config(SMOKE, LONGER)
    key = data_key(cfg)
    env = {**os.environ, "EXO_ARTIFACTS": str(root)}
    proc = subprocess.Popen([sys.executable, "-m", "exo_cli", *args], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    shards = root / "gen-data" / f"{key}.partial" / "runs"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(shards.glob("*.npz"))) < 5:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(list(shards.glob("*.npz")))
    assert 5 <= done < 48, done
    assert not (root / "gen-data" / key / "manifest.json").exists()  # not mistaken as finished
    p = exo(*args, root=root)
    assert p.returncode == 0, p.stderr
    assert "resuming" in p.stdout
    resumed = json.loads((root / "gen-data" / key / "manifest.json").read_text())
    assert resumed["resumed_runs"] >= 5

    other = tmp_path_factory.mktemp("fresh")
    (other / "kernels").symlink_to((root / "kernels").resolve())
    _fresh_folder, fresh = gen_data.run(cfg, workers=2, root=other)
    assert fresh["resumed_runs"] == 0
    assert resumed["content_hash"] == fresh["content_hash"]


def test_dask_local_cluster_gives_the_same_content(root, tmp_path_factory):
    pytest.importorskip("dask.distributed")
    cfg = load_config(SMOKE)
    _, local = gen_data.run(cfg, workers=2, root=root)
    other = tmp_path_factory.mktemp("dask")
    (other / "kernels").symlink_to((root / "kernels").resolve())
    _, dask = gen_data.run(cfg, workers=2, executor="dask", root=other)
    assert dask["executor"] == "dask"
    assert local["content_hash"] == dask["content_hash"]


def test_cached_second_call_and_changed_config(root):
    cfg = load_config(SMOKE)
    folder, _first = gen_data.run(cfg, workers=2, root=root)
    mtime = (folder / "dataset.h5").stat().st_mtime_ns
    folder2, second = gen_data.run(cfg, workers=2, root=root)
    # returned from the manifest: nothing rewritten, no shard folder created
    assert second["cached"] and folder2 == folder
    assert not folder.with_name(folder.name + ".partial").exists()
    assert (folder / "dataset.h5").stat().st_mtime_ns == mtime
    changed = load_config(SMOKE, ["nmpc.du_max=4.5"])
    assert data_key(changed) != data_key(cfg)
    # a section the data does not depend on leaves the key alone
    assert data_key(load_config(SMOKE, ["dnn.epochs=3"])) == data_key(cfg)


def _one_line_error(p, needle):
    assert p.returncode == 2, p.stdout + p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], p.stderr
    assert "Traceback" not in p.stderr


def test_bad_input_one_line_and_nothing_lost(root, tmp_path):
    cfg = load_config(SMOKE)
    folder, _ = gen_data.run(cfg, workers=1, root=root)
    before = (folder / "dataset.h5").read_bytes()
    _one_line_error(exo("gen-data", "--config", str(SMOKE), "--executor", "dask",
                        "--scheduler", "tcp://127.0.0.1:1", "--force", root=root),
                    "--scheduler: cannot reach the Dask scheduler at tcp://127.0.0.1:1")
    _one_line_error(exo("gen-data", "--config", str(SMOKE), "--set", "dataset.trajectories=[]",
                        root=root), "zero runs")
    if os.geteuid() == 0:  # root ignores permission bits: use a folder no one can create
        locked = Path("/proc/exo-no-such-dir")
    else:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
    env_root = locked / "artifacts"
    p = exo("gen-data", "--config", SMOKE, root=env_root)
    _one_line_error(p, "cannot write the output folder")
    assert (folder / "dataset.h5").read_bytes() == before
