"""Fan independent tasks out: over local worker processes, or over a Dask cluster.

Every fan-out stage (gen-data, a DAgger round, the population evaluation, certify) runs
its tasks through one :class:`Executor`, whatever it runs on:

- ``local``: a process pool, one worker per core by default;
- ``dask``: a Dask distributed cluster, a running scheduler (``scheduler="tcp://host:8786"``)
  or, without one, a local cluster of ``workers`` processes.

The interface is the same for both: :meth:`Executor.imap` yields ``(task, fn(task))`` in
completion order, so the caller saves each result as it comes and an interrupted run
resumes from what is saved; the expensive per-process setup (``initializer(*initargs)``:
compiled kernels, controllers) runs once per worker and call, never once per task (on
Dask the arguments are sent to each worker once, not with every task).  Ctrl-C stops the
workers (the pool is terminated, the cluster's futures cancelled) before it propagates.
``fn`` and ``initializer`` must be importable module-level functions.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import uuid
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from exo.core.errors import ExoError

EXECUTORS = ("local", "dask")


def resolve_workers(workers: int | None) -> int:
    """``None`` → one per core; anything below 1 is an input error."""
    n = (os.cpu_count() or 1) if workers is None else workers
    if n < 1:
        raise ExoError(f"workers: must be at least 1 (got {workers}); leave it out for one per "
                       "core", argument="workers")
    return n


def check_executor(executor: str, scheduler: str | None) -> None:
    """One line for an unknown executor, or a scheduler without the Dask executor."""
    if executor not in EXECUTORS:
        raise ExoError(f"executor: must be local or dask (got {executor!r})", argument="executor")
    if scheduler and executor != "dask":
        raise ExoError("scheduler: only meaningful with the dask executor (add --executor dask)",
                       argument="scheduler")


# -- local processes --------------------------------------------------------------------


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
    """Yield ``(task, fn(task))`` in completion order over ``workers`` local processes;
    ``workers ≤ 1`` (or one task) runs in this process.  On any exception (Ctrl-C
    included) the pool is terminated before the exception propagates."""
    tasks = list(tasks)
    if workers <= 1 or len(tasks) <= 1:
        if tasks and initializer is not None:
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


# -- Dask -------------------------------------------------------------------------------

_DASK_READY: set[str] = set()  # on a Dask worker: the calls whose initializer has run here


def _dask_call(task, fn, token, initializer, initargs):
    """One task on a Dask worker; the call's initializer runs once per worker process."""
    if initializer is not None and token not in _DASK_READY:
        initializer(*initargs)
        _DASK_READY.add(token)
    return fn(task)


def connect_dask(scheduler: str | None, workers: int):
    """A Dask client and, without a scheduler, the local cluster of ``workers`` processes
    it talks to; an unreachable scheduler is one line."""
    try:
        from dask.distributed import Client, LocalCluster  # optional: the cluster extra
    except ImportError:
        raise ExoError("executor: dask needs dask.distributed: pip install 'exo[cluster]'",
                       argument="executor") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise ExoError(f"scheduler: cannot reach the Dask scheduler at {scheduler} "
                           f"({type(exc).__name__})", argument="scheduler") from None
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.CRITICAL)
    return Client(cluster), cluster


class Executor:
    """Where a stage's tasks run (see the module's docstring).  Use it as a context
    manager; the cluster is connected on :meth:`connect` or the first :meth:`imap` (so a
    cached stage never starts one) and closed on exit."""

    def __init__(self, kind: str = "local", workers: int | None = None,
                 scheduler: str | None = None):
        check_executor(kind, scheduler)
        self.kind, self.scheduler = kind, scheduler
        self.workers = resolve_workers(workers)
        self._client = self._cluster = None

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def connect(self) -> Executor:
        """Reach the cluster now (a no-op for local processes); :class:`ExoError` if not,
        or if a worker runs several threads (a worker process keeps one set of stateful
        controllers, so its tasks must run one at a time: ``dask worker --nthreads 1``)."""
        if self.kind == "dask" and self._client is None:
            self._client, self._cluster = connect_dask(self.scheduler, self.workers)
            threads = self._client.nthreads()
            if any(n > 1 for n in threads.values()):
                self.close()
                raise ExoError(f"scheduler: its workers run {max(threads.values())} threads "
                               "each; exo needs one per worker process (start them with "
                               "`dask worker ADDRESS --nthreads 1 --nworkers N`)",
                               argument="scheduler")
        return self

    def close(self) -> None:
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        try:
            if client is not None:
                client.close()
        finally:
            if cluster is not None:
                cluster.close()

    def describe(self) -> dict:
        """What a manifest records of it."""
        out: dict = {"executor": self.kind, "workers": self.workers}
        if self.kind == "dask":
            out["scheduler"] = self.scheduler or "local cluster"
            if self._client is not None:
                out["workers"] = len(self._client.scheduler_info().get("workers", {}))
        return out

    def imap(self, fn: Callable[[Any], Any], tasks: Iterable[Any],
             initializer: Callable[..., None] | None = None, initargs: tuple = ()
             ) -> Iterator[tuple[Any, Any]]:
        """Yield ``(task, fn(task))`` in completion order."""
        tasks = list(tasks)
        if self.kind == "local":
            yield from imap_tasks(fn, tasks, self.workers, initializer, initargs)
            return
        if not tasks:
            return
        from dask.distributed import as_completed  # optional: the cluster extra

        client = self.connect()._client
        token = uuid.uuid4().hex  # this call's initializer, once on each worker
        # hash=False: a key of this call's own (content-named data would be shared with the
        # next call on the same arguments, and released under it by this call's cancel)
        [args] = client.scatter([initargs], broadcast=True, hash=False)
        futures = client.map(_dask_call, tasks, fn=fn, token=token, initializer=initializer,
                             initargs=args, pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks, strict=True)}
        try:
            for fut in as_completed(futures):
                yield by_key[fut.key], fut.result()
        except BaseException:
            client.cancel(futures)
            raise
        finally:
            client.cancel(args)


def as_executor(executor: Executor | int | None) -> Executor:
    """An :class:`Executor` as given, or local processes for a worker count (None: one
    per core)."""
    return executor if isinstance(executor, Executor) else Executor("local", executor)
