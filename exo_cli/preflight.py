"""Checks and preparations made before a command's stage runs (they print, stages don't).

The library modules are imported where they are used: the config schema, the squat family
and the CasADi kernels take 0.3 s to import, which ``exo -h`` and ``exo --version`` should
not pay.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from exo.core.artifacts import artifacts_root, ensure_writable
from exo.core.errors import ExoError
from exo.core.parallel import check_executor, resolve_workers
from exo_cli.render import console

if TYPE_CHECKING:
    from exo.pipeline.load import ExoConfig


def load(config: Path, overrides: list[str]) -> ExoConfig:
    from exo.pipeline.load import load_config  # imports the schema and the squat family (casadi)

    return load_config(config, overrides)


def check_fanout(workers: int | None, executor: str, scheduler: str | None) -> None:
    """A fan-out command's --workers, --executor and --scheduler, before anything else."""
    if workers is not None:
        resolve_workers(workers)
    check_executor(executor, scheduler)


def check_writable(stage: str) -> None:
    """Fail before any output when the artifacts root cannot take this stage's folder."""
    try:
        ensure_writable(artifacts_root() / stage)
    except ExoError as exc:
        raise ExoError(f"{exc.lines()[0]}; set EXO_ARTIFACTS to a writable folder") from None


def check_writable_file(path: Path, suffix: str) -> None:
    """An output file the user named: its suffix and a folder that exists, before any work."""
    if path.suffix.lower() != suffix:
        raise ExoError(f"{path}: must end in {suffix}")
    if path.is_dir():
        raise ExoError(f"{path}: is a folder, not a file")
    if not path.parent.is_dir():
        raise ExoError(f"{path}: folder {path.parent} does not exist")


def check_motion(cfg: ExoConfig, where: tuple[str, ...]) -> None:
    """Every recorded squat the command will use, read and checked before any work (a bad
    file is one line); the notes made on the way are printed."""
    from exo.motion.recorded import check_references

    for note in check_references(cfg, where):
        console.print(f"note: {note}", highlight=False)


def prepare_kernels(cfg: ExoConfig) -> None:
    """Compile the NMPC kernels once in this process, saying so, before any worker starts
    (so compile time never counts in a stage's throughput)."""
    from exo.nmpc.kernels import kernels_for, library_cached  # casadi: only when a command compiles

    n = cfg.nmpc
    if n.solver == "interpreted" or library_cached(cfg.simulation.substeps, n.prediction_horizon,
                                                   n.control_horizon):
        return
    check_writable("kernels")
    console.print("compiling NMPC kernels (first run or a rebuilt cache, ~1 min)...")
    kernels_for(cfg)


def learned_model(cfg: ExoConfig, config: Path, overrides: list[str],
                  model: Path | None) -> Path:
    """The model a learned controller runs: ``--model``, else the config's own, else the
    nearest in the store (:func:`exo.pipeline.model_search.find_model`), said in one warning line;
    not in this store but in ./artifacts: one line naming the folder to pass."""
    if model is not None:
        return Path(model)
    from exo.pipeline.model_search import find_model
    from exo_cli.render import warn

    found = find_model(cfg, (lambda: load(config, [])) if overrides else (lambda: None))
    if found.note:  # one line: which model, why, and what differs in its plant
        from exo.net.policy import plant_warning, warned

        plant = plant_warning(found.folder, cfg)
        if plant is not None:
            warned(found.folder, plant)
        warn([found.note + (f"; {plant.split(': ', 1)[1]}" if plant else "")])
    return found.folder
