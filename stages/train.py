"""``exo train``: fit the network to the NMPC's outputs (Section 3.3), on gen-data's dataset
or any dataset of that format; the training itself, its artifact layout and the MSE's
definition are :mod:`exo.learn.training`'s (DAgger's rounds train the same way)."""

from __future__ import annotations

from pathlib import Path

from exo.config.names import INPUT_SETS
from exo.core.progress import SILENT, Progress
from exo.data.dataset import check_dataset
from exo.learn.training import resolve_device, train
from exo.pipeline.load import ExoConfig


def check_inputs(cfg: ExoConfig, dataset: Path, device: str) -> None:
    """Before any work: the device exists and the dataset has the fields ``dnn.inputs``
    needs (one line otherwise)."""
    resolve_device(device)
    check_dataset(dataset, INPUT_SETS[cfg.dnn.inputs])


def run(cfg: ExoConfig, *, dataset: Path, device: str = "cpu", force: bool = False,
        root: Path | None = None, progress: Progress = SILENT,
        stop_after: int | None = None) -> tuple[Path, dict]:
    """Train (or reuse) the model of ``cfg.dnn`` on ``dataset``; return its folder and
    manifest.  ``stop_after`` ends the run after that many epochs as if interrupted."""
    return train(cfg, dataset=dataset, device=device, force=force, root=root,
                 progress=progress, stop_after=stop_after)
