"""What a config reaches in the store, and ``exo store gc``: the store listed with what
reaches each artifact, and the collection that removes what no config reaches, each
removal under the artifact's lock.

Reachability (:func:`config_reach`, :func:`mark_reached`): a config reaches the artifacts
its pipeline uses or would produce, found from the config and what is on disk, as the
stages find them:

* gen-data's dataset (``data_key``), and ``exo train``'s model of that dataset's content
  hash (read from the dataset when it exists);
* with ``dagger.rounds``, every round's dataset and model, round by round as far as they
  exist (the keys of :func:`exo.pipeline.keys.chain`, without its checksum reads), and the
  DAgger summary once every round's model exists;
* the evaluation of the model the config uses (train's, or the last round's), its parts
  alone (``--only unseen``, ``--only population``) and the report of that model and
  evaluation (with the summary's key under DAgger, as the report stage keys it);
* simulate: the artifacts whose manifest records exactly the config part the simulate stage
  reads (``SIMULATE.config(cfg)``) and this package version (its key's remaining input, the
  summary format, lives in ``stages/``, which the library does not import; an artifact of
  an older summary format of the same config is kept);
* export: the artifacts of this package version whose manifest's upstream model hash is the
  config's model's (any precision, any format).

Each stage declares how (``StageSpec.reach``: ``"key"``, ``"manifest"`` or None,
:data:`exo.pipeline.stage_graph.STAGES`); an artifact of a stage with no rule (``motion``, a stage
added without one) is never removed: :data:`NO_RULE`.

A missing upstream artifact means fewer reached ones, never an error.  A ``.partial`` folder
is reached when its key is; a temporary folder never is (only its building process, which
holds the key's lock, uses it).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from filelock import FileLock, Timeout

from exo import __version__
from exo.config.names import LEARNED
from exo.core.artifacts import is_locked
from exo.core.errors import ExoError
from exo.data.dataset import dataset_hash
from exo.pipeline.keys import (
    certify_folders,
    certify_key,
    data_key,
    evaluate_key,
    report_key,
    round_key,
    round_train_config,
    summary_key,
    train_key,
)
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage_graph import (
    CERTIFY,
    DAGGER,
    DAGGER_ROUND,
    EVALUATE,
    GEN_DATA,
    REPORT,
    SIMULATE,
    STAGES,
    TRAIN,
)
from exo.pipeline.store import (
    ARTIFACT,
    LOCK_SUFFIX,
    TEMPORARY,
    Entry,
    load_configs,
    lock_files,
    mark_pinned,
    open_root,
    published_model,
    scan,
)


def _content_hash(dataset: Path) -> str | None:
    if not dataset.is_file():
        return None
    try:
        return dataset_hash(dataset)
    except (ExoError, OSError):
        return None


@dataclass
class Reach:
    """What one config reaches: artifact folders by path, and the rules that match
    simulate and export artifacts by their manifests."""

    folders: set[Path] = field(default_factory=set)
    simulate_config: dict | None = None
    model_hash: str | None = None


def config_reach(cfg: ExoConfig, root: Path) -> Reach:
    """The artifacts ``cfg``'s pipeline uses or would produce under ``root``, found from
    the config and the upstream artifacts that exist (see the module's docstring)."""
    reach = Reach(simulate_config=json.loads(json.dumps(SIMULATE.config(cfg))))
    add = reach.folders.add
    data = GEN_DATA.folder(data_key(cfg), root)
    add(data)
    first = _content_hash(data / "dataset.h5")
    if first is None:
        return reach
    model = TRAIN.folder(train_key(cfg, first), root)
    add(model)
    mhash = published_model(model)
    if mhash is None:
        return reach
    dagger_key = None
    if cfg.dagger.rounds > 0:
        hashes, models, tcfg = [first], [mhash], round_train_config(cfg)
        for r in range(1, cfg.dagger.rounds + 1):
            ds = DAGGER_ROUND.folder(round_key(cfg, r, models[-1], hashes), root)
            add(ds)
            h = _content_hash(ds / "dataset.h5")
            if h is None:
                return reach
            hashes.append(h)
            model = TRAIN.folder(train_key(tcfg, hashes, models[-1]), root)
            add(model)
            if (mhash := published_model(model)) is None:
                return reach
            models.append(mhash)
        dagger_key = summary_key(cfg, models)
        add(DAGGER.folder(dagger_key, root))
    reach.model_hash = mhash
    learned = bool(set(cfg.certify.controllers) & set(LEARNED))
    for design in ("fixed", "sequential"):  # exo certify of this very config
        add(CERTIFY.folder(certify_key(cfg, mhash if learned else None, design), root))
    ev_key = evaluate_key(cfg, model)
    add(EVALUATE.folder(ev_key, root))
    for only in ("unseen", "population"):  # `exo evaluate --only …` of this config
        add(EVALUATE.folder(evaluate_key(cfg, model, only), root))
    add(REPORT.folder(report_key(cfg, model.name, ev_key, dagger_key), root))
    if certs := certify_folders(cfg, model, root):  # a report with the certificates
        add(REPORT.folder(report_key(cfg, model.name, ev_key, dagger_key,
                                     "+".join(c.name for c in certs)), root))
    return reach


def _simulate_matches(entry: Entry, reach: Reach) -> bool:
    return entry.manifest.get("config") == reach.simulate_config


def _export_matches(entry: Entry, reach: Reach) -> bool:
    return reach.model_hash is not None and entry.upstream.get("model") == reach.model_hash


MANIFEST_RULES = {"simulate": _simulate_matches, "export": _export_matches}
"""The rule of every stage whose ``reach`` is ``"manifest"``: does this artifact of this
package version belong to what the config reaches (module doc)?"""


def graph_problems() -> list[str]:
    """Where the declared stage graph and the store's rules disagree (empty: nowhere): a
    ``"manifest"`` stage without a rule.  That :func:`config_reach` computes a folder of
    every ``"key"`` stage is tested on a store holding every one (tests/test_store.py)."""
    return [f"{s.name}: reach 'manifest' but no rule in exo.pipeline.reach.MANIFEST_RULES"
            for s in STAGES.values() if s.reach == "manifest" and s.name not in MANIFEST_RULES]


def _matches(entry: Entry, reach: Reach) -> bool:
    if entry.path.with_name(entry.key) in reach.folders:
        return True
    m = entry.manifest
    if entry.kind != ARTIFACT or m is None or m.get("version") != __version__:
        return False
    rule = MANIFEST_RULES.get(entry.stage) if STAGES[entry.stage].reach == "manifest" else None
    return rule is not None and rule(entry, reach)


NO_RULE = "kept: its stage has no reach rule"
"""What ``reached_by`` holds for an artifact of a stage the store cannot trace to a config
(``StageSpec.reach`` None): gc never removes it."""


def mark_reached(entries: list[Entry], cfgs: list[ExoConfig], root: Path | str,
                 names: list[str] | None = None) -> list[Reach]:
    """Fill every entry's ``reached_by`` with the names (``names``, default each config's
    ``name``) of the configs that reach it (temporary folders are never reached); return
    what each config reaches."""
    root = open_root(root)
    names = names or [c.name for c in cfgs]
    reaches = []
    for cfg, name in zip(cfgs, names, strict=True):
        reach = config_reach(cfg, root)
        reaches.append(reach)
        for e in entries:
            if e.kind != TEMPORARY and _matches(e, reach) and name not in e.reached_by:
                e.reached_by.append(name)
    for e in entries:  # what no rule traces to a config is never unreached
        if e.kind != TEMPORARY and STAGES[e.stage].reach is None and not e.reached_by:
            e.reached_by.append(NO_RULE)
    mark_pinned(entries, root)
    return reaches


def listing(root: Path | str, configs: list[Path]) -> list[Entry]:
    """:func:`scan`, each entry marked with the configs (by file name) that reach it."""
    cfgs = load_configs(configs)
    entries = scan(root)
    mark_reached(entries, cfgs, root, [str(p) for p in configs])
    return entries


@dataclass
class Collection:
    """What ``gc`` removed (or, dry, would remove) and what it kept because it is locked."""

    removed: list[Entry] = field(default_factory=list)
    locked: list[Entry] = field(default_factory=list)
    locks: list[Path] = field(default_factory=list)
    """Lock files removed (or that would be): those of keys with no folder left and no
    config reaching them."""
    dry_run: bool = False

    @property
    def freed(self) -> int:
        return sum(e.size for e in self.removed)


def collect(root: Path | str, configs: list[Path], dry_run: bool = False) -> Collection:
    """Remove every folder no config reaches (``dry_run``: only say which), never one whose
    key's lock another process holds (the lock is taken for the removal, so no build can
    start under it); then the lock files of keys that no config reaches and that have no
    folder left."""
    root = open_root(root)
    cfgs = load_configs(configs)
    entries = scan(root)
    reaches = mark_reached(entries, cfgs, root, [str(p) for p in configs])
    out = Collection(dry_run=dry_run)
    for e in entries:
        if e.reached:
            continue
        if dry_run:
            (out.locked if is_locked(e.path.with_name(e.key)) else out.removed).append(e)
        elif _with_lock(e.lock, lambda e=e: _remove(e.path)):
            out.removed.append(e)
        else:
            out.locked.append(e)
    gone = {id(e) for e in out.removed}
    left = {e.path.with_name(e.key) for e in entries if id(e) not in gone}
    reached = set().union(*(r.folders for r in reaches))
    for path in lock_files(root):
        artifact = path.with_name(path.name[1:-len(LOCK_SUFFIX)])
        if artifact in left or artifact in reached:
            continue
        if dry_run:
            if not is_locked(artifact):
                out.locks.append(path)
        elif _with_lock(path, lambda path=path: path.unlink(missing_ok=True)):
            out.locks.append(path)
    return out


def _remove(folder: Path) -> None:
    """Remove a folder that a build may have removed itself since the scan (a published
    build's work and temporary folders go with it)."""
    try:
        shutil.rmtree(folder)
    except FileNotFoundError:
        pass


def _with_lock(lock: Path, action) -> bool:
    """Run ``action`` holding ``lock`` (taken without waiting); False when another process
    holds it."""
    held = FileLock(lock)
    try:
        held.acquire(timeout=0)
    except Timeout:
        return False
    try:
        action()
    finally:
        held.release()
    return True
