"""Artifact folders: content-addressed, written atomically.

Every stage writes into ``<artifacts>/<stage>/<hash>/``.  A folder is first filled under a
temporary name beside it and then renamed into place, so an interrupted stage never
leaves a folder that looks finished, and an existing good folder is replaced only once
the new one is complete.
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from exo.errors import ExoError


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


MANIFEST = "manifest.json"


def cached_manifest(final: Path) -> dict | None:
    """The manifest of a finished artifact folder, flagged ``cached``; ``None`` when the
    folder has none (never built, or an interrupted build that was never published)."""
    path = final / MANIFEST
    if not path.is_file():
        return None
    manifest = json.loads(path.read_text())
    manifest["cached"] = True
    return manifest


def publish(final: Path, stage: str, key: str, build: Callable[[Path], dict],
            *, config: dict | None = None, upstream: dict | None = None) -> dict:
    """The one way a stage writes its artifact.

    ``build(tmp)`` writes the stage's files into a temporary folder and returns the
    stage's own manifest fields; ``manifest.json`` gets those plus what every stage
    records (stage, key, package version, upstream hashes, resolved config, wall time,
    machine); the folder is then renamed into place (:func:`atomic_dir`).  Returns the
    manifest with ``cached: False``.
    """
    from exo import __version__
    from exo.machine import cpu_model

    t0 = time.perf_counter()
    with atomic_dir(final) as tmp:
        own = build(tmp)
        manifest = {"stage": stage, "key": key, "version": __version__,
                    "upstream": upstream or {}, **own,
                    "publish_wall_time_s": time.perf_counter() - t0,
                    "machine": {"cpu": cpu_model(), "host": platform.node(),
                                "python": platform.python_version()},
                    "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        if config is not None:
            manifest["config"] = config
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
    manifest["cached"] = False
    return manifest
