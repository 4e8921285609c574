"""One cached stage: what every stage's artifact goes through, written once.

A stage is declared by a :class:`StageSpec` (its folder name, the config fields it reads,
those it ignores) and run through a :class:`CachedStage`, which owns the protocol::

    spec.key(cfg, **inputs)        content hash of what the stage reads + upstream hashes
    with spec.open(key, root) as stage:   <root>/<name>/<key>/, locked for this process
        stage.cached(force)        the manifest when intact and not forced, else None
        stage.begin()              the output folder is writable (one-line error otherwise)
        stage.work                 <key>.partial/: finished pieces of an interrupted run
        stage.require_space(n)     one line when the disk has less than n bytes free
        stage.publish(build, ...)  build into a temporary folder, manifest, rename, cleanup

so a stage implements only its computation and its ``build(tmp) -> manifest fields``.  A
damaged artifact (a file whose size or checksum differs from the manifest) is rebuilt and
the new manifest says what was wrong with the old one; the ``.partial`` folder survives
``--force`` and Ctrl-C, so a resumed run reuses what was finished for the same key.

One process builds an artifact at a time: a second command for the same artifact waits for
the first (saying so) and then finds its result cached; two commands for different
artifacts run side by side.  A full disk ends the stage in one line, the finished pieces
kept for the next run and every published artifact intact.
"""

from __future__ import annotations

import errno
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from exo import __version__
from exo.config.cache_keys import content_hash, stage_config
from exo.config.schema import ExoConfig
from exo.core.artifacts import (
    Cached,
    artifact_lock,
    check_cached,
    ensure_writable,
    publish,
    require_space,
    stage_dir,
)
from exo.core.errors import ExoError
from exo.core.progress import SILENT, Progress


@dataclass(frozen=True)
class StageSpec:
    """What a cached stage is: its artifact folder's name, the config it reads, the stages
    it reads from, how the store finds what a config reaches, and its command.

    ``reads`` are the sections or dotted fields of the resolved config the stage's output
    depends on, ``ignores`` the fields among them that change how, not what, it computes
    (they stay out of the key).  ``config_field`` is where that part of the config sits in
    the key: under ``"config"``, or merged at the top level (``None``: the layout the train,
    export and report keys have always had, kept so their artifacts' keys do not move).
    """

    name: str
    reads: tuple[str, ...] = ()
    ignores: tuple[str, ...] = ()
    config_field: str | None = "config"
    upstream: tuple[str, ...] = ()
    """The stages whose artifacts this one reads (its inputs' keys or content hashes are
    in its key): the stage graph (:func:`exo.pipeline.stage_graph.graph_lines`)."""
    reach: str | None = None
    """How ``exo store gc`` tells which of its artifacts a config reaches: ``"key"`` (the
    pipeline's chain computes their keys from the config and the upstream artifacts on
    disk, :func:`exo.pipeline.reach.config_reach`), ``"manifest"`` (a rule on the artifact's
    manifest, :data:`exo.pipeline.reach.MANIFEST_RULES`), or None: no rule, so gc keeps them all."""
    command: str | None = None
    """The ``exo`` command that builds it (None: built inside another stage's command)."""
    example: str | None = None
    """That command's example line (``exo COMMAND -h`` shows it)."""

    def config(self, cfg: ExoConfig | None) -> dict[str, Any]:
        """The part of ``cfg`` this stage reads (recorded in its manifest)."""
        if cfg is None or not self.reads:
            return {}
        return stage_config(cfg, self.reads, self.ignores)

    def key(self, cfg: ExoConfig | None, **inputs: Any) -> str:
        """The artifact key: the config the stage reads, its upstream ``inputs`` (hashes of
        models and datasets, flags that change the output) and the package version.  An
        input given as None is left out (an optional upstream)."""
        part = self.config(cfg)
        obj: dict[str, Any] = {self.config_field: part} if self.config_field else dict(part)
        obj.update({k: v for k, v in inputs.items() if v is not None})
        obj["version"] = __version__
        return content_hash(obj)

    def folder(self, key: str, root: Path | None = None) -> Path:
        return stage_dir(self.name, key, root)

    def open(self, key: str, root: Path | None = None, folder: Path | None = None,
             progress: Progress = SILENT) -> CachedStage:
        """The stage's artifact at ``key`` (or at an explicit ``folder``); use it as a
        context manager (``with``), which holds the artifact's lock (a wait is noted on
        ``progress``)."""
        return CachedStage(self, key, folder or self.folder(key, root), progress)


class CachedStage:
    """One artifact of one stage: locked, found and verified, published once."""

    def __init__(self, spec: StageSpec, key: str, folder: Path, progress: Progress = SILENT):
        self.spec, self.key, self.folder, self.progress = spec, key, folder, progress
        self._found: Cached | None = None
        self._lock = None

    def __enter__(self) -> CachedStage:
        lock = artifact_lock(self.folder, self.progress.note)
        try:
            lock.__enter__()
            self._lock = lock
        except ExoError:
            # a store this process cannot write (a shared read-only one): a cached artifact
            # is still served; a build fails at begin() in one line
            self._lock = None
        self._found = None  # looked up under the lock: what another process published counts
        return self

    def __exit__(self, kind, exc, tb) -> bool:
        lock, self._lock = self._lock, None
        try:
            if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
                raise ExoError(f"{self.folder.parent}: no space left on the device (or the quota is used "
                               f"up); the finished "
                               f"pieces are kept in {self.work} and every published artifact is "
                               "intact: free some space, then run the same command again") from None
        finally:
            if lock is not None:
                lock.__exit__(kind, exc, tb)
        return False

    @property
    def found(self) -> Cached:
        """What is at the artifact's place (looked up once, under the lock when held)."""
        if self._found is None:
            self._found = check_cached(self.folder)
        return self._found

    @property
    def damage(self) -> list[str]:
        """What was wrong with a damaged artifact at this place (empty: none or intact)."""
        return self.found.damage

    def cached(self, force: bool = False) -> dict | None:
        """The verified manifest (``cached: True``), or None to build (``force``, absent or
        damaged)."""
        return None if force else self.found.manifest

    @property
    def work(self) -> Path:
        """``<key>.partial``: the pieces an interrupted build of this very key left behind
        (valid whatever the flags: ``--force`` rebuilds the artifact, it does not throw away
        finished pieces)."""
        return self.folder.with_name(self.folder.name + ".partial")

    def begin(self) -> Path:
        """Check, before any work, that the artifact can be written; return :attr:`work`
        (not created: a stage that resumes makes it)."""
        ensure_writable(self.folder.parent)
        return self.work

    def require_space(self, needed: int, what: str | None = None) -> None:
        """One line, before any work, when the store's disk has less than ``needed`` bytes
        free."""
        require_space(self.folder.parent, needed, what or f"the {self.spec.name} stage")

    def publish(self, build: Callable[[Path], dict], *, cfg: ExoConfig | None = None,
                config: dict | None = None, upstream: dict | None = None) -> dict:
        """Write the artifact (:func:`exo.core.artifacts.publish`) and remove the work folder.

        The manifest records the config this stage reads (from ``cfg``, or ``config`` when
        the stage records something else) and the ``upstream`` hashes.
        """
        if config is None and cfg is not None:
            config = self.spec.config(cfg)
        manifest = publish(self.folder, self.spec.name, self.key, build, config=config,
                           upstream=upstream, replaced=self.damage,
                           config_name=cfg.name if cfg is not None else None)
        shutil.rmtree(self.work, ignore_errors=True)
        return manifest
