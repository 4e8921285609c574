"""What names a recorded squat: ``FILE[:CYCLE]``, the file's content hash, a label by content.

Light on purpose (no SciPy): the cache keys (:mod:`exo.config.cache_keys`, which every config load
imports) name motion files through it; reading them is :mod:`exo.motion.files`',
converting them :mod:`exo.motion.recorded`'s.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from exo.core.errors import ExoError


class MotionError(ExoError):
    """A motion file that cannot be used; the message names the file, the column, the line."""


def file_error(path: Path, what: str) -> MotionError:
    """The error about ``path``: one line that starts with the file."""
    return MotionError(f"{path}: {what}")


def file_sha256(path: str | Path) -> str:
    """The file's SHA-256 (hex); a file that cannot be read is one line naming it."""
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except FileNotFoundError:
        raise file_error(Path(path), "no such file") from None
    except IsADirectoryError:
        raise file_error(Path(path), "is a folder, not a motion file") from None
    except PermissionError:
        raise file_error(Path(path), "cannot be read: permission denied") from None


def reference_label(spec: str) -> str:
    """``FILE[:CYCLE]`` as ``name@sha16[:CYCLE]``: what a recorded squat is called where it
    must not depend on where the file lies (a dataset's runs, the world's draw)."""
    file, cycle = parse_reference(spec)
    return f"{file.name}@{file_sha256(file)[:16]}" + (f":{cycle}" if cycle else "")


def parse_reference(spec: str) -> tuple[Path, int | None]:
    """``FILE`` or ``FILE:CYCLE`` → (path, cycle or None)."""
    head, sep, tail = spec.rpartition(":")
    if sep and tail.isdigit():
        if int(tail) < 1:
            raise MotionError(f"reference: cycle numbers start at 1 (got {spec!r})",
                              argument="reference")
        return Path(head), int(tail)
    return Path(spec), None
