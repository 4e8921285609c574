"""``exo store`` on fabricated stores: which artifacts a config reaches (the pipeline's own
locators agree), ls, verify, gc (dry and real, a locked folder kept), du, bad input."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest
from conftest import REPO, SMOKE

from exo import __version__
from exo.core.artifacts import MANIFEST, file_checksums, lock_path
from exo.net.policy import model_hash
from exo.pipeline import reach as store_reach
from exo.pipeline import store
from exo.pipeline.keys import (
    base_model_folder,
    chain,
    dagger_folder,
    data_key,
    dataset_path,
    evaluate_folder,
    evaluate_key,
    model_folder,
    report_folder,
    report_key,
    round_key,
    round_train_config,
    summary_key,
    train_key,
)
from exo.pipeline.load import load_config, resolved_dict
from exo.pipeline.stage_graph import (
    DAGGER,
    DAGGER_ROUND,
    EVALUATE,
    EXPORT,
    GEN_DATA,
    REPORT,
    SIMULATE,
    STAGES,
    TRAIN,
)
from exo_cli.cli import main


def publish(folder: Path, files: dict[str, bytes] | None = None, **fields) -> Path:
    """An artifact folder as a stage leaves it: its files and a manifest with checksums."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in (files or {"out.bin": os.urandom(300)}).items():
        (folder / name).write_bytes(data)
    manifest = {"stage": folder.parent.name, "key": folder.name, "version": __version__,
                "upstream": {}, "created": "2026-01-01T00:00:00+0000", **fields,
                "files": file_checksums(folder)}
    (folder / MANIFEST).write_text(json.dumps(manifest))
    return folder


def dataset(folder: Path, content_hash: str, cfg) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    with h5py.File(folder / "dataset.h5", "w") as f:
        f.attrs["content_hash"] = content_hash
        f.attrs["config"] = json.dumps(resolved_dict(cfg))
    return publish(folder, {})


def model(folder: Path) -> Path:
    return publish(folder, {"model.json": b'{"layers": [1]}', "model.pt": os.urandom(64),
                            "history.json": b"[]"})


@pytest.fixture
def smoke():
    return load_config(SMOKE)


@pytest.fixture
def fab(tmp_path, smoke):
    """A smoke store: the config's whole pipeline, plus one unreached folder of each kind."""
    root = tmp_path / "store"
    cfg = smoke
    data = dataset(GEN_DATA.folder(data_key(cfg), root), "d0" * 8, cfg)
    m = model(TRAIN.folder(train_key(cfg, "d0" * 8), root))
    ev = publish(EVALUATE.folder(evaluate_key(cfg, m), root),
                 {"metrics.json": b"{}", "results.h5": b""}, upstream={"model": model_hash(m)})
    rep = publish(REPORT.folder(report_key(cfg, m.name, ev.name), root), {"report.html": b"<p>"})
    sim = publish(root / "simulate" / ("51" * 8), config=SIMULATE.config(cfg))
    exp = publish(root / "export" / ("e0" * 8), upstream={"model": model_hash(m)},
                  config=EXPORT.config(cfg))
    exp64 = publish(root / "export" / ("e1" * 8), upstream={"model": model_hash(m)})
    partial = root / "gen-data" / f"{data.name}.partial"
    (partial / "runs").mkdir(parents=True)
    (partial / "runs" / "0.npz").write_bytes(b"x" * 1000)
    reached = {data, m, ev, rep, sim, exp, exp64, partial}

    other = load_config(SMOKE, ["simulate.cycle_time=1.9"])
    junk = {
        dataset(root / "gen-data" / ("aa" * 8), "ff" * 8, cfg),
        model(root / "train" / ("bb" * 8)),
        publish(root / "evaluate" / ("cc" * 8), upstream={"model": "0" * 16}),
        publish(root / "report" / ("dd" * 8)),
        publish(root / "simulate" / ("52" * 8), config=SIMULATE.config(other)),
        publish(root / "simulate" / ("53" * 8), config=SIMULATE.config(cfg), version="0.0.1"),
        publish(root / "export" / ("e2" * 8), upstream={"model": "1" * 16}),
    }
    work = root / "train" / f"{'bb' * 8}.partial"
    work.mkdir()
    (work / "checkpoint.pt").write_bytes(b"y" * 500)
    tmp = root / "train" / f".{m.name}.tmp-abc123"  # a killed build's: reached key or not
    tmp.mkdir()
    (tmp / "model.pt").write_bytes(b"z" * 200)
    junk |= {work, tmp}
    locks = {lock_path(root / "report" / ("dd" * 8)), lock_path(root / "train" / ("bb" * 8)),
             lock_path(root / "evaluate" / ("9" * 16))}  # the last: a failed build's, no folder
    for lock in locks:
        lock.touch()
    keep_lock = lock_path(data)
    keep_lock.touch()
    for other_folder in ("kernels", "policies", "test-cache"):
        (root / other_folder / "x").mkdir(parents=True)
        (root / other_folder / "x" / "lib.so").write_bytes(b"\0" * 100)
    return {"root": root, "cfg": cfg, "reached": reached, "junk": junk, "locks": locks,
            "keep_lock": keep_lock, "model": m, "data": data, "evaluate": ev, "report": rep}


def exo(capsys, *args) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def folders(root: Path) -> set[Path]:
    return {p for stage in root.iterdir() if stage.is_dir() for p in stage.iterdir() if p.is_dir()}


# -- reachability -----------------------------------------------------------------------


def test_reach_agrees_with_the_pipeline_locators(fab):
    cfg, root = fab["cfg"], fab["root"]
    reach = store_reach.config_reach(cfg, root)
    located = {dataset_path(cfg, root).parent, base_model_folder(cfg, root),
               model_folder(cfg, root), evaluate_folder(cfg, model_folder(cfg, root), root),
               report_folder(cfg, root)}
    assert located <= reach.folders
    assert reach.model_hash == model_hash(fab["model"])
    entries = store.scan(root)
    store_reach.mark_reached(entries, [cfg], root)
    assert {e.path for e in entries if e.reached} == fab["reached"]
    assert {e.path for e in entries if not e.reached} == fab["junk"]


def test_missing_upstream_artifacts_mean_fewer_reached(tmp_path, smoke):
    root = tmp_path / "store"
    root.mkdir()
    reach = store_reach.config_reach(smoke, root)  # nothing built: only gen-data's key is known
    assert reach.folders == {GEN_DATA.folder(data_key(smoke), root)}
    assert reach.model_hash is None


def test_reach_follows_dagger_rounds_as_far_as_they_exist(tmp_path):
    cfg = load_config(SMOKE, ["dagger.rounds=2"])
    root = tmp_path / "store"
    data = dataset(GEN_DATA.folder(data_key(cfg), root), "d0" * 8, cfg)
    base = model(TRAIN.folder(train_key(cfg, "d0" * 8), root))
    hashes, prev, tcfg = ["d0" * 8], base, round_train_config(cfg)
    built = [data, base]
    for r in (1, 2):
        ds = dataset(DAGGER_ROUND.folder(round_key(cfg, r, model_hash(prev), hashes), root),
                     f"r{r}" * 8, cfg)
        hashes.append(f"r{r}" * 8)
        prev = model(TRAIN.folder(train_key(tcfg, hashes, model_hash(built[-1])), root))
        built += [ds, prev]
    rounds = chain(cfg, data / "dataset.h5", base, root)
    summary = DAGGER.folder(summary_key(cfg, [model_hash(r.model) for r in rounds]), root)
    publish(summary, {"summary.json": b"{}"})
    reach = store_reach.config_reach(cfg, root)
    assert {r.model for r in rounds} | {r.dataset.parent for r in rounds} <= reach.folders
    assert dagger_folder(cfg, root) in reach.folders
    assert reach.model_hash == model_hash(model_folder(cfg, root))
    # a store holding every stage: config_reach computes a folder of every "key" stage
    assert {f.parent.name for f in reach.folders} >= {
        n for n, s in STAGES.items() if s.reach == "key"}
    last_eval = EVALUATE.folder(evaluate_key(cfg, model_folder(cfg, root)), root)
    assert last_eval in reach.folders
    assert REPORT.folder(report_key(cfg, prev.name, last_eval.name, summary.name), root) \
        in reach.folders

    shutil.rmtree(prev)  # round 2's model not trained yet: its dataset still reached
    reach = store_reach.config_reach(cfg, root)
    assert set(built[:-1]) <= reach.folders
    assert summary not in reach.folders and reach.model_hash is None


# -- ls ---------------------------------------------------------------------------------


def test_ls_lists_every_folder_with_its_reach(fab, capsys):
    root = fab["root"]
    rc, out, _ = exo(capsys, "store", "ls", "--root", root, "--config", SMOKE)
    assert rc == 0
    lines = {line.split()[1]: line for line in out.splitlines()[2:]}
    for path in fab["reached"]:
        assert lines[path.name].split()[-1] == "reached", lines[path.name]
    for path in fab["junk"]:
        assert lines[path.name].split()[-1] in ("unreached", "—"), lines[path.name]
    assert "partial" in lines[f"{fab['data'].name}.partial"]
    assert "temporary" in lines[f".{fab['model'].name}.tmp-abc123"]
    assert " smoke " in lines[fab["data"].name]  # the config name from the dataset's attrs
    assert f"model:{model_hash(fab['model'])[:8]}" in lines[fab["evaluate"].name]
    assert not any(name in out for name in ("kernels", "policies", "test-cache"))
    stages = [line.split()[0] for line in out.splitlines()[2:]]
    order = list(store.stage_names())
    assert stages == sorted(stages, key=order.index)


def test_ls_without_configs_uses_the_repository_configs(fab, capsys, monkeypatch):
    assert store.default_configs(REPO) == sorted((REPO / "configs").glob("*.yaml"))
    monkeypatch.chdir(REPO / "docs")
    rc, out, _ = exo(capsys, "store", "ls", "--root", fab["root"])
    row = next(line for line in out.splitlines() if fab["report"].name in line)
    assert rc == 0 and row.split()[-1] == "reached"
    monkeypatch.chdir(fab["root"])
    rc, _, err = exo(capsys, "store", "ls", "--root", fab["root"])
    assert rc == 2 and "--config" in err and "configs/*.yaml" in err


def test_bad_input_is_one_line_and_exit_2(fab, tmp_path, capsys):
    rc, _, err = exo(capsys, "store", "ls", "--root", tmp_path / "nope")
    assert rc == 2 and err.count("error:") == 1 and "nope" in err
    for sub in ("verify", "du", "gc"):
        rc, _, err = exo(capsys, "store", sub, "--root", tmp_path / "nope")
        assert rc == 2 and err.count("error:") == 1, sub
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: " + str(SMOKE) + "\nnmpc: {no_such_field: 1}\n")
    rc, _, err = exo(capsys, "store", "gc", "--root", fab["root"], "--config", SMOKE,
                     "--config", bad)
    assert rc == 2 and err.count("error:") == 1 and str(bad) in err
    assert folders(fab["root"]) >= fab["junk"]  # nothing removed


# -- verify -----------------------------------------------------------------------------


def test_verify_finds_a_truncated_file(fab, capsys):
    root = fab["root"]
    rc, out, _ = exo(capsys, "store", "verify", "--root", root)
    assert rc == 0 and "all intact" in out
    victim = fab["model"] / "model.pt"
    victim.write_bytes(victim.read_bytes()[:10])
    (fab["report"] / MANIFEST).unlink()
    rc, out, _ = exo(capsys, "store", "verify", "--root", root)
    assert rc == 1
    damaged = [line for line in out.splitlines() if line.startswith("damaged:")]
    assert len(damaged) == 2
    line = next(x for x in damaged if str(fab["model"]) in x)
    assert "model.pt: 10 bytes, manifest says 64" in line
    assert any(str(fab["report"]) in x and "manifest.json: missing" in x for x in damaged)


# -- gc ---------------------------------------------------------------------------------


def test_gc_dry_run_lists_exactly_the_unreached_and_deletes_nothing(fab, capsys):
    root = fab["root"]
    before = folders(root)
    rc, out, _ = exo(capsys, "store", "gc", "--root", root, "--config", SMOKE, "--dry-run")
    assert rc == 0
    listed = {Path(line.split()[2]) for line in out.splitlines()
              if line.startswith("would remove ")}
    assert listed == fab["junk"] | fab["locks"]
    assert folders(root) == before and all(lock.exists() for lock in fab["locks"])
    freed = sum(store.disk_bytes(p) for p in fab["junk"])
    from exo_cli.store import human

    assert f"would free {human(freed)} ({len(fab['junk'])} folders, 3 lock files)" in out


def test_gc_removes_the_unreached_and_nothing_else(fab, capsys):
    root = fab["root"]
    rc, out, _ = exo(capsys, "store", "gc", "--root", root, "--config", SMOKE)
    assert rc == 0
    assert folders(root) - {root / d / "x" for d in ("kernels", "policies", "test-cache")} \
        == fab["reached"]
    assert not any(lock.exists() for lock in fab["locks"]) and fab["keep_lock"].exists()
    for d in ("kernels", "policies", "test-cache"):
        assert (root / d / "x" / "lib.so").read_bytes() == b"\0" * 100
    assert store.verify_store(root).damaged == []
    rc, out, _ = exo(capsys, "store", "gc", "--root", root, "--config", SMOKE, "--dry-run")
    assert rc == 0 and "nothing to remove" in out


HOLD = """
import sys
from filelock import FileLock
from exo.core.artifacts import lock_path
from pathlib import Path
with FileLock(lock_path(Path(sys.argv[1]))):
    print("held", flush=True)
    sys.stdin.read()
"""


def test_gc_keeps_a_folder_whose_lock_another_process_holds(fab, capsys):
    root = fab["root"]
    victim = root / "train" / ("bb" * 8)
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(victim)], cwd=REPO,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        rc, out, err = exo(capsys, "store", "gc", "--root", root, "--config", SMOKE, "--dry-run")
        assert rc == 0 and str(victim) not in out  # neither the artifact nor its .partial
        assert f"would keep {victim} (artifact): another process holds its lock" in err
        rc, out, err = exo(capsys, "store", "gc", "--root", root, "--config", SMOKE)
        assert rc == 0
        assert victim.is_dir() and (root / "train" / f"{victim.name}.partial").is_dir()
        assert lock_path(victim).exists()
        kept = [line for line in err.splitlines() if str(victim) in line]
        assert kept and all("another process holds its lock" in line for line in kept)
        assert not (root / "gen-data" / ("aa" * 8)).exists()  # the rest went
    finally:
        holder.communicate("")
    rc, out, _ = exo(capsys, "store", "gc", "--root", root, "--config", SMOKE)
    assert rc == 0 and not victim.exists() and not lock_path(victim).exists()


# -- du ---------------------------------------------------------------------------------


def test_du_sums_every_stage_and_the_total(fab, capsys):
    root = fab["root"]
    expected = {}
    for stage in store.stage_names():
        if (root / stage).is_dir():
            n = os.lstat(root / stage).st_blocks * 512
            for dirpath, dirnames, filenames in os.walk(root / stage):
                n += sum(os.lstat(os.path.join(dirpath, x)).st_blocks * 512
                         for x in dirnames + filenames)
            expected[stage] = n
    assert store.disk_usage(root) == expected
    rc, out, _ = exo(capsys, "store", "du", "--root", root)
    assert rc == 0
    rows = {line.split("│")[1].strip(): line.split("│")[3].strip()
            for line in out.splitlines() if line.count("│") == 4}
    assert rows.pop("total") == str(sum(expected.values()))
    assert rows == {k: str(v) for k, v in expected.items()}
    entries = store.scan(root)  # every folder's size in ls adds up to its stage's (+ the
    for stage, n in expected.items():  # stage folder itself and its lock files)
        inside = sum(e.size for e in entries if e.stage == stage)
        locks = sum(os.lstat(p).st_blocks * 512 for p in (root / stage).glob(".*.lock"))
        assert inside + os.lstat(root / stage).st_blocks * 512 + locks == n


# -- the real smoke pipeline ------------------------------------------------------------


def test_the_smoke_pipeline_store_is_all_reached(pipeline, tmp_path, capsys):
    root = tmp_path / "copy"
    shutil.copytree(pipeline["root"], root, symlinks=True)
    rc, out, _ = exo(capsys, "store", "gc", "--root", root, "--config", SMOKE, "--dry-run")
    assert rc == 0 and "would remove" not in out and "nothing to remove" in out
    rc, out, _ = exo(capsys, "store", "ls", "--root", root, "--config", SMOKE)
    rows = out.splitlines()[2:]
    assert {r.split()[0] for r in rows} >= {"gen-data", "train", "evaluate", "report"}
    assert all(r.split()[-1] == "reached" for r in rows), out
    rc, out, _ = exo(capsys, "store", "verify", "--root", root)
    assert rc == 0


# -- the declared stage graph -----------------------------------------------------------


def test_the_stage_graph_is_whole_and_the_store_has_every_declared_rule():
    """Every upstream is a stage, every reach rule known; every "manifest" stage has its
    rule in the store (that config_reach computes every "key" stage: the DAgger store's
    test above)."""
    from exo.pipeline.stage_graph import check_graph

    assert check_graph() == [] and store_reach.graph_problems() == []


def test_gc_keeps_the_artifacts_of_a_stage_without_a_reach_rule(fab, capsys, monkeypatch):
    """A stage registered with no rule (a new one whose author wrote none, or motion) is
    never collected: the store cannot tell which config its artifacts belong to.  The
    planted stage's artifact and work folder survive gc, and ls says why."""
    from exo.pipeline.stage import StageSpec

    root = fab["root"]
    monkeypatch.setitem(STAGES, "planted", StageSpec("planted", command="planted"))
    art = publish(root / "planted" / ("ab" * 8), {"out.bin": b"1"})
    work = root / "planted" / f"{'cd' * 8}.partial"
    work.mkdir()
    rc, out, _ = exo(capsys, "store", "gc", "--root", root, "--config", SMOKE)
    assert rc == 0 and art.is_dir() and work.is_dir()
    assert str(art) not in out
    rc, out, _ = exo(capsys, "store", "ls", "--root", root, "--config", SMOKE)
    assert rc == 0 and "kept (no rule)" in out
    # the same stage declared as found by manifest, with no rule for it: said, not guessed
    monkeypatch.setitem(STAGES, "planted", StageSpec("planted", reach="manifest"))
    assert store_reach.graph_problems() == [
        "planted: reach 'manifest' but no rule in exo.pipeline.reach.MANIFEST_RULES"]


def test_every_command_has_its_example_and_the_graph_is_in_the_docs():
    """The CLI's examples come from the stages' declarations (and bench's own), one for
    every command; docs/architecture.md holds the graph as graph_lines() writes it."""
    from exo.pipeline.stage_graph import graph_lines
    from exo_cli.cli import EXAMPLES
    from exo_cli.commands import COMMANDS

    assert set(COMMANDS) <= set(EXAMPLES), set(COMMANDS) - set(EXAMPLES)
    for name, line in EXAMPLES.items():
        assert line.startswith(f"exo {name} "), (name, line)
    # every stage's command is one the CLI has (a group's too), and shows the stage's example
    from typer.testing import CliRunner

    from exo_cli.cli import app

    for spec in STAGES.values():
        if spec.command is None:
            continue
        out = CliRunner().invoke(app, [*spec.command.split(), "-h"], env={"COLUMNS": "400"})
        assert out.exit_code == 0, (spec.name, out.output)
        assert spec.example in " ".join(out.output.split()), (spec.name, spec.example)
    text = (SMOKE.parents[1] / "docs" / "architecture.md").read_text()
    assert "\n".join(graph_lines()) in text, "regenerate the graph: python -m exo.pipeline.stage_graph"
