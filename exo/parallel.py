"""Fan independent tasks out over local worker processes (one per core by default).

The expensive per-process setup (compiled kernels, a controller) runs once per worker in
the pool's initializer, never once per task; results come back as they finish,
so the caller can save each one at once and an interrupted run resumes from what is saved.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from exo.errors import ExoError


def resolve_workers(workers: int | None) -> int:
    """``None`` → one per core; anything below 1 is an input error."""
    n = (os.cpu_count() or 1) if workers is None else workers
    if n < 1:
        raise ExoError(f"workers: must be at least 1 (got {workers}); leave it out for one per "
                       "core", argument="workers")
    return n


def _worker_init(initializer, initargs) -> None:
    """Workers ignore Ctrl-C: the parent catches it, terminates the pool and reports once
    (otherwise every worker prints its own traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if initializer is not None:
        initializer(*initargs)


def _call(args):
    fn, task = args
    return task, fn(task)


def imap_tasks(fn: Callable[[Any], Any], tasks: Iterable[Any], workers: int,
               initializer: Callable[..., None] | None = None, initargs: tuple = ()
               ) -> Iterator[tuple[Any, Any]]:
    """Yield ``(task, fn(task))`` in completion order; ``workers ≤ 1`` runs in this process.

    ``fn`` and ``initializer`` must be importable module-level functions.  On any
    exception (Ctrl-C included) the pool is terminated before the exception propagates.
    """
    tasks = list(tasks)
    if workers <= 1 or len(tasks) <= 1:
        if initializer is not None:
            initializer(*initargs)
        for task in tasks:
            yield task, fn(task)
        return
    ctx = mp.get_context("fork" if hasattr(os, "fork") else "spawn")
    with ctx.Pool(min(workers, len(tasks)), initializer=_worker_init,
                  initargs=(initializer, initargs)) as pool:
        try:
            yield from pool.imap_unordered(_call, [(fn, t) for t in tasks], chunksize=1)
        except BaseException:
            pool.terminate()
            raise
