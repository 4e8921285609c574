"""The artifact store as a whole: what is in it, what is damaged, what is pinned.

Silent (it never prints): every function returns data and raises :class:`ExoError` for bad
input; ``exo store`` (:mod:`exo_cli.store`) prints.  The store's layout (only the folders
of the registered stages, :data:`exo.pipeline.stage_graph.STAGES`, are ever read or removed: the
root's ``kernels/``, ``policies/`` and ``test-cache/`` are never touched)::

    <root>/<stage>/<key>/                 an artifact (its manifest.json lists its files)
    <root>/<stage>/<key>.partial/         finished pieces of an interrupted build of <key>
    <root>/<stage>/.<key>.tmp-*/          a build being written (renamed to <key> when done)
    <root>/<stage>/.<key>.old-<pid>/      an artifact being replaced (removed once it is)
    <root>/<stage>/.<key>.lock            the lock of <key>, held by the process building it

What a config reaches, and ``exo store gc``, are :mod:`exo.pipeline.reach`'s.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import h5py

from exo.core.artifacts import MANIFEST, lock_path, verify
from exo.core.errors import ConfigError, ExoError
from exo.net.policy import model_hash
from exo.pipeline.load import ExoConfig, load_config
from exo.pipeline.stage_graph import (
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


def published_model(folder: Path) -> str | None:
    """The model's hash when ``folder`` holds a published model, else None."""
    if not all((folder / n).is_file() for n in (MANIFEST, "model.json", "model.pt")):
        return None
    try:
        return model_hash(folder)
    except OSError:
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
    if e.stage == TRAIN.name and (h := published_model(e.path)) is not None:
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


