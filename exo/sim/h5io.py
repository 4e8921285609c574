"""HDF5 writing and reading of run time series (plain h5py, readable anywhere)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import h5py
import numpy as np

if TYPE_CHECKING:
    from exo.sim.simulator import RunResult


def write_run(path: Path, runs: dict[str, RunResult], attrs: dict, mode: str = "w",
              group_attrs: dict[str, dict] | None = None) -> None:
    """Write each run as a group of compressed datasets, one row per control step.

    ``runs`` maps group paths (``"robot"``, ``"unseen/hybrid"``) to runs; ``attrs`` go on
    the file, ``group_attrs`` on the named (possibly parent) groups.
    """
    with h5py.File(path, mode) as f:
        for key, val in attrs.items():
            f.attrs[key] = val
        for name, run in runs.items():
            g = f.require_group(name)
            g.attrs.update(outcome=run.outcome, reason=run.reason, controller=run.controller,
                           wall_time=run.wall_time)
            for key, arr in run.series.items():
                g.create_dataset(key, data=np.asarray(arr), compression="gzip",
                                 compression_opts=4, shuffle=True)
        for name, a in (group_attrs or {}).items():
            f.require_group(name).attrs.update(a)


def read_group(path: Path, group: str) -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        return {k: v[()] for k, v in f[group].items() if isinstance(v, h5py.Dataset)}
