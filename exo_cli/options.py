"""The options several commands share, each defined once (typer ``Annotated`` aliases)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

ConfigOpt = Annotated[Path, typer.Option("--config", "-c", metavar="FILE", help="YAML config file.")]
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
    "--force", metavar="", help="Redo this command's work even when a cached artifact matches.")]

OPTION_OF = {"workers": "--workers", "override": "--set", "model": "--model",
             "executor": "--executor", "scheduler": "--scheduler"}
"""The option that sets each library argument an error or hint names (exo.errors)."""
