"""``exo gen-data``: the NMPC closed-loop dataset (SPEC §7), planned, parallel, resumable.

The plan (:func:`exo.data.plan.plan`) is the grid ``dataset.trajectories × bodies × cycle_times ×
control_steps`` in that nesting order, or ``dataset.sampling``'s draws over the population;
the rollouts (:func:`exo.learn.rollouts.build_dataset`) fan out to worker processes or a Dask
cluster and resume after an interrupt.  Layout::

    <artifacts>/gen-data/<key>/            finished artifact (renamed into place whole)
        dataset.h5                          the format: exo.data.dataset
        manifest.json                       resolved config, code version, plan hash,
                                            counts, content hash, wall time
    <artifacts>/gen-data/<key>.partial/     work in progress (kept on interrupt)
        runs/<run_id>.npz                   one finished rollout each, written atomically
"""

from __future__ import annotations

from pathlib import Path

from exo.core.parallel import Executor
from exo.core.progress import SILENT, Progress
from exo.data.plan import RunSpec
from exo.evaluate.stability import loop_warnings
from exo.learn.rollouts import generate
from exo.pipeline.load import ExoConfig


def preflight(cfg: ExoConfig, specs: list[RunSpec]) -> list[str]:
    """Warnings of the pre-run NMPC loop check for every body and control step planned
    (none when another expert teaches: the check linearises the paper's NMPC)."""
    if cfg.dataset.expert != "nmpc":
        return []
    return loop_warnings(cfg, [(s.mass, s.height, s.control_step) for s in specs])


def run(cfg: ExoConfig, *, workers: int | None = None, executor: str = "local",
        scheduler: str | None = None, force: bool = False, root: Path | None = None,
        progress: Progress = SILENT) -> tuple[Path, dict]:
    """Generate (or reuse) the dataset; return its folder and manifest.

    Raises :class:`ExoError` before any work for a zero-run plan, an unwritable output
    folder or an unreachable scheduler.
    """
    with Executor(executor, workers, scheduler) as ex:
        return generate(cfg, root=root, executor=ex, force=force, progress=progress)
