"""The options several commands share, each defined once (typer ``Annotated`` aliases)."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Annotated

import typer
import yaml

PAPER = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"


@functools.cache
def _paper() -> dict:
    try:
        return yaml.safe_load(PAPER.read_text()) or {}
    except (OSError, yaml.YAMLError):
        return {}


def default_of(key: str) -> str:
    """``key`` and its value in configs/paper.yaml, for an option's help (the key alone
    where the file is not there: an installed package without the repository)."""
    value = _paper()
    for part in key.split("."):
        if not isinstance(value, dict) or part not in value:
            return key
        value = value[part]
    shown = "null" if value is None else str(value).lower() if isinstance(value, bool) else value
    return f"{key}, {shown} in configs/paper.yaml"

ConfigOpt = Annotated[Path, typer.Option("--config", "-c", metavar="FILE", help="YAML config file.")]
MassOpt = Annotated[float | None, typer.Option(
    metavar="KG", help=f"Body mass, kg (default: {default_of('simulate.body.mass')}).")]
HeightOpt = Annotated[float | None, typer.Option(
    metavar="M", help=f"Body height, m (default: {default_of('simulate.body.height')}).")]
ModelOpt = Annotated[Path | None, typer.Option(
    metavar="FOLDER", help="Model folder from `exo train` (default: this config's).")]
WorkersOpt = Annotated[int | None, typer.Option(
    metavar="N", help="Worker processes (default: one per core).")]
ExecutorOpt = Annotated[str, typer.Option(
    metavar="NAME", help="local (worker processes) | dask (a Dask cluster).")]
SchedulerOpt = Annotated[str | None, typer.Option(metavar="ADDRESS",
    help="Dask scheduler address, e.g. tcp://host:8786 (default with --executor dask: a "
         "local cluster of --workers processes).")]
SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", metavar="KEY=VALUE", help="Dotted override, e.g. nmpc.du_max=4 (repeatable).")]
ForceOpt = Annotated[bool, typer.Option(
    "--force", metavar="", help=("Rebuild the artifact even when a cached one matches (the finished "
                                 "pieces an interrupted run left are kept and reused)."))]

OPTION_OF = {"workers": "--workers", "override": "--set", "model": "--model",
             "executor": "--executor", "scheduler": "--scheduler"}
"""The option that sets each library argument an error or hint names (exo.core.errors)."""
