"""Artifact folders: content-addressed, written atomically.

Every stage writes into ``<artifacts>/<stage>/<hash>/``.  A folder is first filled under a
temporary name beside it and then renamed into place, so an interrupted stage never
leaves a folder that looks finished, and an existing good folder is replaced only once
the new one is complete.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from filelock import FileLock, Timeout

from exo import __version__
from exo.core.errors import ExoError
from exo.core.machine import cpu_model


def artifacts_root() -> Path:
    """Root of all artifacts: ``$EXO_ARTIFACTS`` or ``./artifacts``."""
    return Path(os.environ.get("EXO_ARTIFACTS", "artifacts"))


def stage_dir(stage: str, key: str, root: Path | None = None) -> Path:
    return (root or artifacts_root()) / stage / key


def ensure_writable(folder: Path) -> None:
    """Fail early, in one line, when ``folder`` cannot be created or written (a real probe
    file, since permission bits say nothing to root)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".probe-"):
            pass
    except OSError as exc:
        raise ExoError(f"{folder}: cannot write the output folder "
                       f"({exc.strerror or type(exc).__name__})") from None


@contextmanager
def atomic_dir(final: Path) -> Iterator[Path]:
    """Yield a temporary folder that becomes ``final`` when the block succeeds."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.tmp-"))
    tmp.chmod(0o755)  # readable by others, as any published folder (mkdtemp makes 0700)
    try:
        yield tmp
        if final.exists():
            old = final.with_name(f".{final.name}.old-{os.getpid()}")
            os.rename(final, old)
            os.rename(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def lock_path(folder: Path) -> Path:
    """``<parent>/.<name>.lock``: the lock of an artifact folder, held by the one process
    that builds it (its ``.partial`` work and its publishing)."""
    return folder.with_name(f".{folder.name}.lock")


@contextmanager
def artifact_lock(folder: Path, on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold ``folder``'s lock for the block; if another process holds it, say so through
    ``on_wait`` and wait.  An ``fcntl`` lock: the kernel drops it when its holder exits, so a
    killed process never leaves a lock that blocks (on a network file system without
    ``flock`` two machines are not kept apart)."""
    ensure_writable(folder.parent)
    lock = FileLock(lock_path(folder))
    try:
        lock.acquire(timeout=0)
    except Timeout:
        if on_wait is not None:
            on_wait(f"{folder}: another process is building this artifact; waiting for it "
                    "(Ctrl-C to stop waiting)")
        lock.acquire()
    try:
        yield
    finally:
        lock.release()


def is_locked(folder: Path) -> bool:
    """Whether a process holds ``folder``'s lock now (this one included, through another
    lock object)."""
    path = lock_path(folder)
    if not path.exists():
        return False
    lock = FileLock(path)
    try:
        lock.acquire(timeout=0)
    except Timeout:
        return True
    lock.release()
    return False


def free_bytes(folder: Path) -> int:
    """Free bytes on the file system that holds ``folder`` (or its nearest existing
    ancestor)."""
    path = Path(folder)
    while not path.exists() and path != path.parent:
        path = path.parent
    return shutil.disk_usage(path).free


def require_space(folder: Path, needed: int, what: str) -> None:
    """One line, before any work, when ``folder``'s file system has less than ``needed``
    bytes free (``what``: what the bytes are for)."""
    free = free_bytes(folder)
    if free < needed:
        raise ExoError(f"{folder}: {free / 1e6:,.0f} MB free, {what} needs about "
                       f"{needed / 1e6:,.0f} MB; free some space or set EXO_ARTIFACTS to "
                       "another disk")


MANIFEST = "manifest.json"
CHECKSUM = "blake2b-128"


def save_json(path: Path, data) -> None:
    """Write ``data`` as JSON atomically (a temporary file renamed into place): a work
    file is either whole or absent, whenever the process is stopped."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


def load_json(path: Path):
    """A work file written by :func:`save_json`, or None when it is missing; a damaged
    one is deleted (and so recomputed)."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        path.unlink(missing_ok=True)
        return None


def file_checksum(path: Path) -> str:
    """BLAKE2b (128-bit) of a file, read in 4 MiB blocks (0.5 s for the 324 MB paper
    dataset here)."""
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as fh:
        while block := fh.read(1 << 22):
            h.update(block)
    return h.hexdigest()


def file_checksums(folder: Path) -> dict[str, dict]:
    """``{relative path: {size, blake2b-128}}`` of every file of an artifact folder except
    its manifest."""
    out = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.name != MANIFEST:
            out[str(path.relative_to(folder))] = {"size": path.stat().st_size,
                                                  CHECKSUM: file_checksum(path)}
    return out


def verify(folder: Path, manifest: dict) -> list[str]:
    """What differs between an artifact folder and the checksums its manifest recorded
    (sizes first, so a truncated file costs no read); empty when intact.  A manifest
    without checksums (written before they were recorded) cannot be checked."""
    files = manifest.get("files", {}) if isinstance(manifest, dict) else None
    if not isinstance(files, dict) or not all(
            isinstance(r, dict) and isinstance(r.get("size"), int) and isinstance(r.get(CHECKSUM), str)
            for r in files.values()):
        return [f"{MANIFEST}: not an exo manifest (its files table is missing or malformed)"]
    problems = []
    for name, rec in files.items():
        path = folder / name
        if not path.is_file():
            problems.append(f"{name}: missing")
        elif path.stat().st_size != rec["size"]:
            problems.append(f"{name}: {path.stat().st_size:,} bytes, manifest says {rec['size']:,}")
        elif file_checksum(path) != rec[CHECKSUM]:
            problems.append(f"{name}: checksum differs from the manifest's")
    return problems


@dataclass
class Cached:
    """What a stage finds at its artifact's place: a verified manifest, or the damage that
    makes it rebuild (``manifest`` None)."""

    manifest: dict | None
    damage: list[str]


def check_cached(final: Path) -> Cached:
    """The manifest of a finished artifact folder, flagged ``cached``, if every file it
    lists is intact; otherwise ``manifest=None`` and, for a damaged folder, what is wrong
    (never built, or an interrupted build that was never published: no damage)."""
    path = final / MANIFEST
    if not path.is_file():
        return Cached(None, [])
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError):
        return Cached(None, [f"{MANIFEST}: not readable JSON"])
    damage = verify(final, manifest)
    if damage:
        return Cached(None, damage)
    manifest["cached"] = True
    return Cached(manifest, [])


def publish(final: Path, stage: str, key: str, build: Callable[[Path], dict],
            *, config: dict | None = None, upstream: dict | None = None,
            replaced: list[str] | None = None, config_name: str | None = None) -> dict:
    """The one way a stage writes its artifact.

    ``build(tmp)`` writes the stage's files into a temporary folder and returns the
    stage's own manifest fields; ``manifest.json`` gets those plus what every stage
    records (stage, key, package version, upstream hashes, resolved config, wall time,
    machine, every file's size and checksum); the folder is then renamed into place
    (:func:`atomic_dir`).  ``replaced`` is the damage of the artifact this one replaces.
    Returns the manifest with ``cached: False``.
    """
    t0 = time.perf_counter()
    with atomic_dir(final) as tmp:
        own = build(tmp)
        manifest = {"stage": stage, "key": key, "version": __version__,
                    "upstream": upstream or {}, **own,
                    "publish_wall_time_s": time.perf_counter() - t0,
                    "machine": {"cpu": cpu_model(), "host": platform.node(),
                                "python": platform.python_version()},
                    "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        if replaced:
            manifest["replaced_damaged_artifact"] = replaced
        if config is not None:
            manifest["config"] = config
        if config_name is not None:  # the config's `name` (exo store ls), whatever it reads
            manifest["config_name"] = config_name
        manifest["files"] = file_checksums(tmp)
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
    manifest["cached"] = False
    return manifest
