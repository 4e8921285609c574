"""Artifact folders: content-addressed, written atomically.

Every stage writes into ``<artifacts>/<stage>/<hash>/``.  A folder is first filled under a
temporary name beside it and then renamed into place, so an interrupted stage never
leaves a folder that looks finished, and an existing good folder is replaced only once
the new one is complete.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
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
