"""Every config field a stage reads while it runs is in its key.

A recorder on the config sections (:class:`exo.config.section.Strict`) notes each field a stage
reads, by its dotted path from the config's root, while the stage runs in this process
(one worker) on a small smoke variant; each stage's recorded fields must be covered by what
its key holds (``StageSpec.reads``) or be among the fields it names as changing how, not
what, it computes (``StageSpec.ignores``).  This replaces a hand-picked list of fields per
stage: a field read and forgotten in the key is found whatever it is.  The recorder sees
attribute reads only (a section hashed whole through ``model_dump`` is not a read here), so
it can miss a field, never invent one.
"""

from __future__ import annotations

import contextlib

import pytest
from conftest import SMOKE

from exo.config import registry
from exo.config.section import Strict
from exo.pipeline.load import load_config
from exo.pipeline.stage_graph import CERTIFY, EVALUATE, GEN_DATA, SIMULATE, TRAIN

_PATHS: dict[int, str] = {}
_KEEP: list = []  # the sections whose ids are in _PATHS stay alive while recorded


@contextlib.contextmanager
def recording():
    """Within: every field read of any config (an ``ExoConfig`` is a root) is added to the
    yielded set as a dotted path; lists of sections share their field's path."""
    reads: set[str] = set()
    original = Strict.__getattribute__

    def path_of(obj) -> str | None:
        if type(obj).__name__ == "ExoConfig":
            return ""
        return _PATHS.get(id(obj))

    def getattribute(self, name):
        value = original(self, name)
        if name.startswith("_") or name not in type(self).model_fields:
            return value
        base = path_of(self)
        if base is None:
            return value
        path = f"{base}.{name}" if base else name
        children = value if isinstance(value, list | tuple) else [value]
        sections = [v for v in children if isinstance(v, Strict)]
        if sections:
            for v in sections:
                _PATHS[id(v)] = path
                _KEEP.append(v)
        else:
            reads.add(path)
        return value

    Strict.__getattribute__ = getattribute
    try:
        yield reads
    finally:
        Strict.__getattribute__ = original
        _PATHS.clear()
        _KEEP.clear()


METADATA = ("name",)
"""Read to label what a stage writes (the config's name in a manifest), never to compute."""

BY_MODEL = ("dnn.inputs",)
"""Read by the stages that load a trained model, to check it against the config: the model's
hash, in their keys, covers its input set."""


def _covered(path: str, prefixes) -> bool:
    return any(path == p or path.startswith(p + ".") for p in prefixes)


def _in_part(path: str, part: dict) -> bool:
    """Whether the key's config part holds ``path`` (or a list or value above it)."""
    node = part
    for name in path.split("."):
        if not isinstance(node, dict):
            return True  # a list of sections, or a value above the field
        if name not in node:
            return False
        node = node[name]
    return True


def _left_out_on_purpose(path: str, cfg) -> bool:
    """A field the key leaves out while it holds what every config meant before it existed
    (exo.config.cache_keys: LEFT_OUT_AT, a null world's fields)."""
    from exo.config.cache_keys import LEFT_OUT_AT, OFF_WHEN_NULL, WITH_WORLD, _get, resolved_dict

    full = resolved_dict(cfg)
    for p, value in LEFT_OUT_AT.items():
        if _covered(path, (p,)) and _get(full, p, ...) == value:
            return True
    return full.get("world") is None and _covered(path, (*OFF_WHEN_NULL, *WITH_WORLD))


def _uncovered(reads: set[str], spec, cfg=None, extra: tuple[str, ...] = ()) -> list[str]:
    """The fields read that the stage's key does not hold: not in its config part (its
    reads as the key resolves them for ``cfg``), not ignored on purpose."""
    part = spec.config(cfg) if cfg is not None else None
    out = []
    for r in sorted(reads):
        held = _in_part(r, part) if part is not None else _covered(r, spec.reads)
        if held or _covered(r, (*spec.ignores, *METADATA, *extra)):
            continue
        if cfg is not None and _left_out_on_purpose(r, cfg):
            continue
        out.append(r)
    return out


def test_the_recorder_sees_reads_and_misses_none_it_should(smoke_cfg):
    """Not vacuous: a read through the root, through a nested section and through a list
    of sections are each recorded by path; an unread field is not."""
    with recording() as reads:
        _ = smoke_cfg.nmpc.du_max
        _ = smoke_cfg.evaluation.population.heights
        _ = [t.amplitude for t in smoke_cfg.disturbance.terms]
    assert reads == {"nmpc.du_max", "evaluation.population.heights", "disturbance.terms.amplitude"}
    assert _uncovered({"dnn.epochs", "nmpc.solver", "name"}, GEN_DATA) == ["dnn.epochs"]
    assert _uncovered({"dnn.epochs", "nmpc.du_max"}, GEN_DATA, smoke_cfg) == ["dnn.epochs"]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The smoke config shrunk further (one body, one step, two epochs, one population
    cell): what each stage reads does not depend on how many runs it makes."""
    from conftest import fresh_root

    cfg = load_config(SMOKE, [
        "dataset.bodies=[{mass: 60.0, height: 1.65}]", "dataset.control_steps=[0.002]",
        "dnn.epochs=2", "evaluation.population.heights=[1.45]", "evaluation.population.bmi=[18.0]",
        # every registered controller on the unseen case (the registry-only ones included)
        f"evaluation.controllers=[{', '.join(registry.names())}]",
        "certify.epsilon=0.5", "certify.confidence=0.5"])
    return cfg, fresh_root(tmp_path_factory.mktemp("reads"))


def test_every_field_a_stage_reads_is_in_its_key(small):
    """gen-data, train, evaluate, simulate (every registered controller) and certify, each run
    in this process on the small config: every field read is in the stage's key (or is a
    how-not-what field it ignores)."""
    from stages import certify, evaluate, gen_data, simulate, train

    cfg, root = small
    found = {}
    with recording() as reads:
        data, _ = gen_data.run(cfg, workers=1, root=root, force=True)
    found["gen-data"] = (set(reads), GEN_DATA, cfg, ())
    with recording() as reads:
        model, _ = train.run(cfg, dataset=data / "dataset.h5", root=root, force=True)
    found["train"] = (set(reads), TRAIN, cfg, ())
    with recording() as reads:
        evaluate.run(cfg, model=model, root=root, workers=1, force=True)
    found["evaluate"] = (set(reads), EVALUATE, cfg, BY_MODEL)
    for controller in registry.names():
        c = cfg.model_copy(update={"simulate": cfg.simulate.model_copy(
            update={"controller": controller, "cycle_time": 1.0})})
        with recording() as reads:
            simulate.run(c, root=root, force=True, model=model)
        found[f"simulate {controller}"] = (set(reads), SIMULATE, c, BY_MODEL)
    with recording() as reads:
        certify.run(cfg, model=model, root=root, workers=1, force=True)
    found["certify"] = (set(reads), CERTIFY, cfg, BY_MODEL)
    from exo.pipeline.stage import StageSpec
    from exo.pipeline.stage_graph import DAGGER, DAGGER_ROUND
    from stages import dagger

    # one command builds three kinds of artifact (each round's data, its model, the
    # summary): its reads are held to what the three keys hold together
    d = load_config(SMOKE, [
        "dataset.bodies=[{mass: 60.0, height: 1.65}]", "dataset.control_steps=[0.002]",
        "dnn.epochs=2", "dagger.rounds=1", "dagger.epochs=2", "dagger.sampling.runs=2",
        "evaluation.population.heights=[1.45]", "evaluation.population.bmi=[18.0]"])
    with recording() as reads:
        dagger.run(d, dataset=data / "dataset.h5", model=model, workers=1, root=root, force=True)
    specs = (DAGGER_ROUND, TRAIN, DAGGER)
    union = StageSpec("dagger", tuple(r for s in specs for r in s.reads),
                      tuple(i for s in specs for i in s.ignores))
    found["dagger"] = (set(reads), union, d, BY_MODEL)
    assert {"dagger.rounds", "dagger.epochs"} <= reads  # the rounds ran here
    missing = {name: _uncovered(r, spec, c, extra) for name, (r, spec, c, extra) in found.items()}
    assert all(f[0] for f in found.values()), "a stage read nothing: the recorder is off"
    assert missing == {name: [] for name in found}, missing
