"""The artifact store as a whole: what is in it, what is damaged, what no config reaches.

Silent (it never prints): every function returns data and raises :class:`ExoError` for bad
input; ``exo store`` (:mod:`exo_cli.store`) prints.  The store's layout (only the folders
of the registered stages, :data:`exo.pipeline.stage_graph.STAGES`, are ever read or removed: the
root's ``kernels/``, ``policies/`` and ``test-cache/`` are never touched)::

    <root>/<stage>/<key>/                 an artifact (its manifest.json lists its files)
    <root>/<stage>/<key>.partial/         finished pieces of an interrupted build of <key>
    <root>/<stage>/.<key>.tmp-*/          a build being written (renamed to <key> when done)
    <root>/<stage>/.<key>.old-<pid>/      an artifact being replaced (removed once it is)
    <root>/<stage>/.<key>.lock            the lock of <key>, held by the process building it

Reachability (:func:`reached_by`): a config reaches the artifacts its pipeline uses or
would produce, found from the config and what is on disk, as the stages find them:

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
import os
import shutil
import stat
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import h5py
from filelock import FileLock, Timeout

from exo import __version__
from exo.config.names import LEARNED
from exo.core.artifacts import MANIFEST, is_locked, lock_path, verify
from exo.core.errors import ConfigError, ExoError
from exo.data.dataset import dataset_hash
from exo.net.policy import model_hash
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
from exo.pipeline.load import ExoConfig, load_config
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

ARTIFACT, PARTIAL, TEMPORARY = "artifact", "partial", "temporary"
"""What an entry of a stage folder is."""

PARTIAL_SUFFIX = ".partial"
LOCK_SUFFIX = ".lock"
TEMP_MARKERS = (".tmp-", ".old-")


# -- the root and the configs -----------------------------------------------------------


def open_root(root: Path | str) -> Path:
    """``root`` as a Path, or one line when there is no such folder."""
    root = Path(root)
    if not root.is_dir():
        what = "not a folder:" if root.exists() else "no such folder"
        raise ExoError(f"root: {what} {root} (the artifacts root: set EXO_ARTIFACTS or pass "
                       "another one)", argument="root")
    return root


def stage_names() -> tuple[str, ...]:
    """The registered stages' folder names, in pipeline order."""
    return tuple(STAGES)


def default_configs(start: Path | None = None) -> list[Path]:
    """Every ``configs/*.yaml`` of the repository ``start`` (default: the working folder)
    is in: the nearest folder, ``start`` or above, that has them."""
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        found = sorted((folder / "configs").glob("*.yaml"))
        if found:
            return found
    raise ExoError(f"config: no configs/*.yaml in {here} or above; name the configs whose "
                   "artifacts to keep", argument="config")


def load_configs(paths: Iterable[Path]) -> list[ExoConfig]:
    """Every config, or a :class:`ConfigError` with one line per file that fails to load
    (the file named first)."""
    cfgs, problems = [], []
    for path in paths:
        try:
            cfgs.append(load_config(path))
        except ExoError as exc:
            text = "; ".join(exc.problem_lines())
            problems.append(text if text.startswith(str(path)) else f"{path}: {text}")
    if problems:
        raise ConfigError(problems)
    return cfgs


# -- what is in the store ---------------------------------------------------------------


@dataclass
class Entry:
    """One folder of a stage: an artifact, a ``.partial`` work folder or a temporary one."""

    stage: str
    key: str
    kind: str
    path: Path
    size: int
    """Bytes on disk (allocated blocks, as ``du`` counts them) of the folder."""
    created: str
    """The manifest's ``created``; for a folder without a readable manifest, its mtime."""
    manifest: dict | None = None
    upstream: dict = field(default_factory=dict)
    config_name: str | None = None
    reached_by: list[str] = field(default_factory=list)
    """Names of the given configs that reach it (empty: unreached)."""

    @property
    def reached(self) -> bool:
        return bool(self.reached_by)

    @property
    def lock(self) -> Path:
        """The lock of this entry's key (``.partial`` and temporary folders share it)."""
        return lock_path(self.path.with_name(self.key))


def disk_bytes(path: Path) -> int:
    """Bytes on disk of a file or a folder and everything under it (symbolic links not
    followed; a hard-linked file counted once)."""
    total, seen = 0, set()
    stack = [str(path)]
    try:
        st = os.lstat(path)
    except OSError:
        return 0
    total += st.st_blocks * 512
    if not stat.S_ISDIR(st.st_mode):
        return total
    while stack:
        try:
            it = os.scandir(stack.pop())
        except OSError:
            continue
        with it:
            for e in it:
                try:
                    st = e.stat(follow_symlinks=False)
                except OSError:
                    continue
                if st.st_nlink > 1 and not stat.S_ISDIR(st.st_mode):
                    if (st.st_dev, st.st_ino) in seen:
                        continue
                    seen.add((st.st_dev, st.st_ino))
                total += st.st_blocks * 512
                if stat.S_ISDIR(st.st_mode):
                    stack.append(e.path)
    return total


def _mtime(path: Path) -> str:
    """A folder's mtime in the manifests' ``created`` format (local time)."""
    ts = os.lstat(path).st_mtime
    return datetime.fromtimestamp(ts).astimezone().strftime("%Y-%m-%dT%H:%M:%S%z")


def _created_ts(text: str) -> float:
    try:
        return datetime.strptime(text, "%Y-%m-%dT%H:%M:%S%z").timestamp()
    except (TypeError, ValueError):
        return 0.0


def classify(name: str) -> tuple[str, str] | None:
    """``(kind, key)`` of a folder name in a stage folder, None for anything else."""
    if name.startswith("."):
        for marker in TEMP_MARKERS:
            if marker in name:
                return TEMPORARY, name[1:name.index(marker)]
        return None
    if name.endswith(PARTIAL_SUFFIX):
        return PARTIAL, name[:-len(PARTIAL_SUFFIX)]
    return ARTIFACT, name


def read_manifest(folder: Path) -> dict | None:
    """The folder's manifest, None when it has none or it is not readable JSON."""
    try:
        manifest = json.loads((folder / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return manifest if isinstance(manifest, dict) else None


H5_WITH_CONFIG = ("dataset.h5", "results.h5", "run.h5")
"""Files whose ``config`` attribute is the whole resolved config (its ``name`` with it)."""


JSON_WITH_CONFIG_NAME = ("table.json", "certificate.json", "metrics.json")
"""Files that record the config's ``name`` as ``config_name`` (report, certify, evaluate)."""


def _config_name(folder: Path, manifest: dict | None) -> str | None:
    if isinstance((manifest or {}).get("config_name"), str):  # every stage's, since it is recorded
        return manifest["config_name"]
    config = (manifest or {}).get("config")
    if isinstance(config, dict) and isinstance(config.get("name"), str):
        return config["name"]
    for name in JSON_WITH_CONFIG_NAME:
        path = folder / name
        if path.is_file():
            try:
                value = json.loads(path.read_text()).get("config_name")
            except (OSError, ValueError, AttributeError):
                value = None
            if isinstance(value, str):
                return value
    for name in H5_WITH_CONFIG:
        path = folder / name
        if path.is_file():
            try:
                with h5py.File(path, "r") as f:
                    value = f.attrs.get("config")
                return json.loads(value).get("name") if value is not None else None
            except (OSError, ValueError, AttributeError):
                return None
    return None


def scan(root: Path | str) -> list[Entry]:
    """Every artifact, ``.partial`` and temporary folder of the registered stages' folders,
    manifests read (no checksums), sorted by stage (pipeline order), then created."""
    root = open_root(root)
    entries = []
    names = stage_names()
    for stage in names:
        folder = root / stage
        if not folder.is_dir():
            continue
        for e in os.scandir(folder):
            if not e.is_dir(follow_symlinks=False):
                continue
            kind_key = classify(e.name)
            if kind_key is None:
                continue
            kind, key = kind_key
            path = Path(e.path)
            manifest = read_manifest(path) if kind == ARTIFACT else None
            created = (manifest or {}).get("created") or _mtime(path)
            upstream = (manifest or {}).get("upstream") or {}
            entries.append(Entry(stage, key, kind, path, disk_bytes(path), str(created), manifest,
                                 upstream if isinstance(upstream, dict) else {},
                                 _config_name(path, manifest) if kind == ARTIFACT else None))
    order = {s: i for i, s in enumerate(names)}
    entries.sort(key=lambda x: (order[x.stage], _created_ts(x.created), x.kind != ARTIFACT,
                                x.path.name))
    _inherit_names(entries)
    return entries


# -- the artifacts' own graph: upstream hashes to folders ---------------------------------


def _ids(e: Entry) -> list[str]:
    """The hashes other manifests name this artifact by: its key, a dataset's content hash,
    a model's hash."""
    out = [e.key]
    m = e.manifest or {}
    if isinstance(m.get("content_hash"), str):
        out.append(m["content_hash"])
    if e.stage == TRAIN.name and (h := _model(e.path)) is not None:
        out.append(h)
    return out


def _upstream_ids(e: Entry) -> list[str]:
    out = []
    for value in e.upstream.values():
        for v in value if isinstance(value, list) else [value]:
            out += [p for p in str(v).split("+") if p and p != "None"]
    return out


def upstream_closure(entries: list[Entry], start: Iterable[Entry]) -> list[Entry]:
    """``start`` and every artifact they were made from, upstream of upstream (from the
    manifests' ``upstream`` hashes: keys, dataset content hashes, model hashes)."""
    index: dict[str, list[Entry]] = {}
    for e in entries:
        if e.kind == ARTIFACT:
            for i in _ids(e):
                index.setdefault(i, []).append(e)
    seen: dict[int, Entry] = {}
    todo = list(start)
    while todo:
        e = todo.pop()
        if id(e) in seen:
            continue
        seen[id(e)] = e
        for u in _upstream_ids(e):
            todo += index.get(u, [])
    return list(seen.values())


def _inherit_names(entries: list[Entry]) -> None:
    """An artifact that records no config name (one made before names were recorded) takes
    its upstream artifact's: a model its dataset's, an export its model's."""
    index: dict[str, Entry] = {}
    for e in entries:
        if e.kind == ARTIFACT:
            for i in _ids(e):
                index.setdefault(i, e)
    for _ in range(3):  # dataset → model → evaluation, export, ...
        for e in entries:
            if e.kind == ARTIFACT and e.config_name is None:
                names = [index[u].config_name for u in _upstream_ids(e)
                         if u in index and index[u].config_name]
                e.config_name = names[0] if names else None


# -- pins: artifacts kept whatever the configs ------------------------------------------

PINS = "pins.json"
"""``<root>/pins.json``: ``{"pinned": ["<stage>/<key>", ...]}``, the artifacts ``exo store
pin`` keeps (with everything upstream of them) through every ``gc``."""

PINNED = "pinned"
"""What ``reached_by`` holds for a pinned artifact and its upstream ones."""


def read_pins(root: Path | str) -> list[str]:
    """The pinned artifacts, ``<stage>/<key>`` each (none: an empty list)."""
    try:
        data = json.loads((Path(root) / PINS).read_text())
    except (OSError, ValueError):
        return []
    pins = data.get("pinned") if isinstance(data, dict) else None
    return [p for p in pins if isinstance(p, str)] if isinstance(pins, list) else []


def _write_pins(root: Path, pins: list[str]) -> None:
    tmp = root / f".{PINS}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps({"pinned": sorted(set(pins))}, indent=2) + "\n")
    os.replace(tmp, root / PINS)


def find_artifact(root: Path | str, target: str | Path) -> Entry:
    """The artifact ``target`` names: its folder (as ``exo`` printed it), ``<stage>/<key>``
    or a key (or a unique prefix of one, 6 characters at least)."""
    root = open_root(root)
    entries = [e for e in scan(root) if e.kind == ARTIFACT]
    text = str(target).rstrip("/")
    path = Path(text)
    for e in entries:
        if path.exists() and path.resolve() == e.path.resolve():
            return e
    parts = text.split("/")
    stage, key = (parts[-2], parts[-1]) if len(parts) >= 2 else (None, parts[-1])
    hits = [e for e in entries if (stage is None or e.stage == stage)
            and len(key) >= 6 and e.key.startswith(key)]
    if len(hits) == 1:
        return hits[0]
    what = "names no artifact" if not hits else f"matches {len(hits)} artifacts"
    raise ExoError(f"{target}: {what} in {root} (give the folder `exo` printed, STAGE/KEY or "
                   "a longer key; `exo store ls` lists them)")


def pin(root: Path | str, targets: list[str | Path]) -> list[Entry]:
    """Pin each target (:func:`find_artifact`): ``gc`` keeps it and what it was made from."""
    root = open_root(root)
    found = [find_artifact(root, t) for t in targets]  # every target checked before writing
    _write_pins(root, read_pins(root) + [f"{e.stage}/{e.key}" for e in found])
    return found


def unpin(root: Path | str, targets: list[str | Path]) -> list[str]:
    """Unpin each target (a pin whose artifact is gone is named by ``<stage>/<key>``)."""
    root = open_root(root)
    pins = read_pins(root)
    gone = []
    for t in targets:
        name = str(t).rstrip("/")
        if name not in pins:
            e = find_artifact(root, t)
            name = f"{e.stage}/{e.key}"
        if name not in pins:
            raise ExoError(f"{t}: not pinned (`exo store pin` lists the pins)")
        pins.remove(name)
        gone.append(name)
    _write_pins(root, pins)
    return gone


def mark_pinned(entries: list[Entry], root: Path | str) -> list[Entry]:
    """Mark every pinned artifact and everything upstream of it :data:`PINNED` (with its
    ``.partial`` folder); return them."""
    pins = set(read_pins(root))
    start = [e for e in entries if e.kind == ARTIFACT and f"{e.stage}/{e.key}" in pins]
    kept = upstream_closure(entries, start)
    keys = {(e.stage, e.key) for e in kept}
    for e in entries:
        if e.kind != TEMPORARY and (e.stage, e.key) in keys and PINNED not in e.reached_by:
            e.reached_by.append(PINNED)
    return kept


def lock_files(root: Path | str) -> list[Path]:
    """Every ``.<key>.lock`` file of the registered stages' folders."""
    root = open_root(root)
    out = []
    for stage in stage_names():
        folder = root / stage
        if folder.is_dir():
            out += sorted(p for p in folder.iterdir()
                          if p.name.startswith(".") and p.name.endswith(LOCK_SUFFIX)
                          and p.is_file())
    return out


# -- reachability -----------------------------------------------------------------------


def _content_hash(dataset: Path) -> str | None:
    if not dataset.is_file():
        return None
    try:
        return dataset_hash(dataset)
    except (ExoError, OSError):
        return None


def _model(folder: Path) -> str | None:
    """The model's hash when ``folder`` holds a published model, else None."""
    if not all((folder / n).is_file() for n in (MANIFEST, "model.json", "model.pt")):
        return None
    try:
        return model_hash(folder)
    except OSError:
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
    mhash = _model(model)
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
            if (mhash := _model(model)) is None:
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
    return [f"{s.name}: reach 'manifest' but no rule in exo.pipeline.store.MANIFEST_RULES"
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


# -- verify -----------------------------------------------------------------------------


@dataclass
class Damage:
    """An artifact whose files differ from its manifest, and how (one item per file)."""

    entry: Entry
    problems: list[str]


@dataclass
class Verification:
    checked: int
    """Artifacts checked."""
    damaged: list[Damage]


def verify_store(root: Path | str) -> Verification:
    """Check every artifact's files against its manifest's sizes and checksums
    (:func:`exo.core.artifacts.verify`); a missing or unreadable manifest is damage too.  Work
    and temporary folders are not artifacts and are not checked."""
    checked, out = 0, []
    for e in scan(root):
        if e.kind != ARTIFACT:
            continue
        checked += 1
        if e.manifest is None:
            what = "not readable JSON" if (e.path / MANIFEST).exists() else "missing"
            out.append(Damage(e, [f"{MANIFEST}: {what}"]))
            continue
        problems = verify(e.path, e.manifest)
        if problems:
            out.append(Damage(e, problems))
    return Verification(checked, out)


# -- du ---------------------------------------------------------------------------------


def disk_usage(root: Path | str) -> dict[str, int]:
    """Bytes on disk per stage folder present (everything in it: artifacts, work and
    temporary folders, lock files), in pipeline order."""
    root = open_root(root)
    return {s: disk_bytes(root / s) for s in stage_names() if (root / s).is_dir()}


# -- gc ---------------------------------------------------------------------------------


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
