"""The one cached-stage protocol (exo.pipeline.stage), tested once for every registered stage: key,
lookup, verification against the manifest, the resumable work folder, publish, cleanup."""

import json
import os

import pytest
from conftest import SMOKE

from exo import __version__
from exo.config import registry
from exo.config.cache_keys import LEFT_OUT_AT, OFF_WHEN_NULL, _get, _motion_files
from exo.core.errors import ExoError
from exo.pipeline.load import apply_overrides, content_hash, load_config, resolved_dict, validate
from exo.pipeline.stage import StageSpec
from exo.pipeline.stage_graph import STAGES


def _write(tmp, text="payload"):
    (tmp / "out.txt").write_text(text)
    (tmp / "sub").mkdir()
    (tmp / "sub" / "more.bin").write_bytes(os.urandom(64))
    return {"answer": 42}


@pytest.fixture(params=sorted(STAGES))
def spec(request):
    return STAGES[request.param]


def test_every_registered_stage_reads_fields_the_config_has(spec, smoke_cfg):
    """A misspelt entry in ``reads`` would make the stage's key blind to the field it
    meant: every path must resolve in the resolved config."""
    tree = resolved_dict(smoke_cfg)
    for path in spec.reads:
        node = tree
        for part in path.split("."):
            assert part in node, (spec.name, path)
            node = node[part]
    off = {p for p in OFF_WHEN_NULL if tree.get(p) is None}  # left out while null
    part = spec.config(smoke_cfg)
    heads = {p.split(".")[0] for p in spec.reads} - off
    # a section read only through fields at their old values is left out (LEFT_OUT_AT);
    # one whose part names a motion file gains the motion section
    for head in list(heads):
        fields = [p for p in spec.reads if p.split(".")[0] == head]
        if all(p in LEFT_OUT_AT and _get(tree, p) == LEFT_OUT_AT[p] for p in fields):
            heads.discard(head)
    if _motion_files(part):
        heads.add("motion")
    # a registered controller's own section, at its defaults, is left out (exo.config.registry)
    heads -= {n for n, m in registry.sections().items()
              if tree.get(n) == m().model_dump(mode="json")}
    # the calibration section is read by the population only when it calibrates its people
    if "evaluation" in spec.reads and not _get(tree, "evaluation.population.calibrate", False):
        heads.discard("calibration")
    if "simulation" in spec.reads:  # the whole section: how the plant and the NMPC compute (NUMERICS)
        heads.add("numerics")
    assert set(part) == heads


def test_publish_then_reopen_is_a_verified_cache_hit(tmp_path):
    """The protocol is the same object for every stage (the registered specs differ only in
    what they read, tested above), so one spec stands for all here and below."""
    spec = StageSpec("any")
    stage = spec.open("k1", tmp_path)
    assert stage.cached() is None and stage.damage == []
    assert stage.begin() == stage.folder.with_name("k1.partial")
    manifest = stage.publish(_write, upstream={"model": "m"})
    assert not manifest["cached"] and manifest["stage"] == spec.name and manifest["key"] == "k1"
    assert manifest["answer"] == 42 and manifest["upstream"] == {"model": "m"}
    assert set(manifest["files"]) == {"out.txt", "sub/more.bin"}
    again = spec.open("k1", tmp_path)
    assert again.cached()["cached"] is True and again.cached()["answer"] == 42
    assert again.cached(force=True) is None  # --force rebuilds
    # nothing but the artifact is left beside it (no temporary or work folder)
    assert sorted(p.name for p in stage.folder.parent.iterdir()) == ["k1"]


@pytest.mark.parametrize("damage", ["truncate", "flip", "delete", "manifest", "shape"])
def test_a_damaged_artifact_is_rebuilt_and_the_new_manifest_says_why(damage, tmp_path):
    spec = StageSpec("any")
    spec.open("k", tmp_path).publish(_write)
    folder = spec.folder("k", tmp_path)
    target = folder / "out.txt"
    if damage == "truncate":
        target.write_text("pay")
    elif damage == "flip":
        target.write_text("PAYLOAD")  # same size: only the checksum sees it
    elif damage == "delete":
        target.unlink()
    elif damage == "manifest":
        (folder / "manifest.json").write_text("{not json")
    else:  # JSON, but not a manifest: damage to report, not an exception
        (folder / "manifest.json").write_text(json.dumps({"files": {"out.txt": {}}}))
    stage = spec.open("k", tmp_path)
    assert stage.cached() is None and len(stage.damage) == 1
    manifest = stage.publish(_write)
    assert manifest["replaced_damaged_artifact"] == stage.damage
    assert spec.open("k", tmp_path).cached() is not None
    assert (folder / "out.txt").read_text() == "payload"


def test_an_interrupted_build_publishes_nothing_and_keeps_the_work(tmp_path):
    spec = StageSpec("any")
    stage = spec.open("k", tmp_path)
    work = stage.begin()
    work.mkdir()
    (work / "piece-1").write_text("done")

    def broken(tmp):
        (tmp / "half").write_text("x")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        stage.publish(broken)
    assert not stage.folder.exists()
    assert sorted(p.name for p in stage.folder.parent.iterdir()) == ["k.partial"]
    # the same key resumes from the finished piece, even under --force; publish cleans up
    resumed = spec.open("k", tmp_path)
    assert resumed.cached(force=True) is None and (resumed.work / "piece-1").is_file()
    resumed.publish(_write)
    assert not resumed.work.exists() and resumed.folder.is_dir()


def test_a_published_artifact_is_replaced_only_once_the_new_one_is_complete(tmp_path):
    spec = StageSpec("any")
    spec.open("k", tmp_path).publish(_write)
    with pytest.raises(RuntimeError):
        spec.open("k", tmp_path).publish(lambda tmp: (_ for _ in ()).throw(RuntimeError()))
    assert spec.open("k", tmp_path).cached() is not None  # the old one is intact


def test_begin_refuses_an_unwritable_root_in_one_line(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    stage = StageSpec("any").open("k", blocker)
    with pytest.raises(ExoError) as exc:
        stage.begin()
    assert "\n" not in str(exc.value) and "cannot write" in str(exc.value)


def test_the_key_covers_what_the_stage_reads_and_nothing_else(smoke_cfg):
    """Against the key written out by hand: sorted-key JSON of the config part, the
    inputs and the version (exo.pipeline.load.content_hash)."""
    spec = StageSpec("s", reads=("nmpc", "dnn.epochs"), ignores=("nmpc.solver",))

    def cfg(*o):
        return validate(apply_overrides(resolved_dict(smoke_cfg), list(o)))

    base = cfg()
    # nmpc.actuator_model means nothing without a world (exo.config.cache_keys.WITH_WORLD)
    expect = {"config": {"nmpc": {k: v for k, v in resolved_dict(base)["nmpc"].items()
                                  if k not in ("solver", "actuator_model")},
                         "dnn": {"epochs": base.dnn.epochs}},
              "model": "abc", "version": __version__}
    assert spec.key(base, model="abc") == content_hash(expect)
    assert spec.key(base, model="abc", init=None) == spec.key(base, model="abc")
    assert spec.key(base, model="abd") != spec.key(base, model="abc")
    assert spec.key(cfg("dnn.epochs=3")) != spec.key(base)
    assert spec.key(cfg("nmpc.du_max=4")) != spec.key(base)
    for same in ("nmpc.solver=interpreted", "dnn.seed=9", "evaluation.n_cycles=3"):
        assert spec.key(cfg(same)) == spec.key(base), same
    flat = StageSpec("s", reads=("dnn.epochs",), config_field=None)
    assert flat.key(base, x=1) == content_hash({"dnn": {"epochs": base.dnn.epochs}, "x": 1,
                                                "version": __version__})


def test_a_stage_manifest_records_the_config_it_reads(tmp_path):
    cfg = load_config(SMOKE)
    spec = StageSpec("s", reads=("straps",))
    manifest = spec.open("k", tmp_path).publish(_write, cfg=cfg)
    on_disk = json.loads((spec.folder("k", tmp_path) / "manifest.json").read_text())
    assert manifest["config"] == on_disk["config"] == {"straps": resolved_dict(cfg)["straps"]}
