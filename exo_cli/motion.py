"""``exo motion``: recorded squats in (import, show).

The work is :mod:`exo.motion.recorded`'s and :mod:`stages.motion`'s; this module parses the options
and prints.  docs/motion.md has the formats, the coordinate maps and the conversion.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from exo.core.errors import ExoError
from exo.pipeline.stage_graph import MOTION
from exo_cli.errors import user_errors
from exo_cli.options import ConfigOpt, ForceOpt, SetOpt, default_of
from exo_cli.preflight import load
from exo_cli.render import console

motion_app = typer.Typer(
    no_args_is_help=True, context_settings={"help_option_names": ["-h", "--help"]},
    help="Recorded squats (OpenSim .mot/.sto, CSV): see what exo finds in a file, import it "
         "as a validated reference (then exo simulate --reference FILE[:CYCLE]).")

FileArg = Annotated[Path, typer.Argument(metavar="FILE", help="A .mot, .sto or .csv motion file.")]
MassOpt = Annotated[float | None, typer.Option(
    metavar="KG", help=f"The subject's mass, kg (default: {default_of('simulate.body.mass')}).")]
HeightOpt = Annotated[float | None, typer.Option(
    metavar="M", help=f"The subject's height, m (default: {default_of('simulate.body.height')}).")]
UnitsOpt = Annotated[str | None, typer.Option(
    metavar="deg|rad", help="The angles' units, when the file does not say (inDegrees, \\[deg] names).")]
CoordinatesOpt = Annotated[str | None, typer.Option(
    "--coordinates", metavar="NAME", help=(
        "The OpenSim model whose coordinates the file holds: auto | gait2392 | gait2354 | "
        f"rajagopal | lai_uhlrich | custom (default: {default_of('motion.model')}); custom: "
        "motion.coordinates in the config."))]
OldModelOpt = Annotated[str | None, typer.Option("--model", hidden=True, metavar="NAME")]
"""The option's old name, kept to say the new one (``--model`` is a trained network's
folder in every other command)."""


def _renamed(old: str | None) -> None:
    if old is not None:
        raise ExoError(f"--model: exo motion's coordinate model is now --coordinates (e.g. "
                       f"--coordinates {old}); --model is a trained network's folder elsewhere")
SideOpt = Annotated[str | None, typer.Option(metavar="r|l|mean", help="Which leg (default r).")]
StepOpt = Annotated[float | None, typer.Option(
    metavar="S", help=f"Resampling step, s (default: {default_of('simulate.control_step')}).")]


def _load(config: Path, set_, mass, height, units, model, side, step):
    overrides = list(set_ or [])
    for key, val in (("motion.model", model), ("motion.side", side), ("motion.units", units),
                     ("simulate.body.mass", mass), ("simulate.body.height", height),
                     ("simulate.control_step", step)):
        if val is not None:
            overrides.append(f"{key}={json.dumps(val)}")
    return load(config, overrides)


def print_summary(s: dict) -> None:
    console.print(f"{s['file']}: {s['rows']} rows at {s['rate_hz']:.1f} Hz ({s['duration']:.2f} s "
                  f"from t = {s['t0']:g} s), resampled every {s['step'] * 1e3:g} ms; model "
                  f"{s['model']}, body height {s['body']['height']:g} m", highlight=False,
                  markup=False)
    t = Table(title="exo's angles")
    for c in ("angle", "from column", "min °", "max °"):
        t.add_column(c, justify="left" if c in ("angle", "from column") else "right")
    names = {"theta1": "θ1 shank (90° − dorsiflexion)", "theta2": "θ2 knee flexion",
             "theta3": "θ3 hip (trunk − thigh)"}
    for k, (lo, hi) in s["range_deg"].items():
        t.add_row(names[k], escape(s["columns"][k]), f"{lo + 0.0:.1f}", f"{hi + 0.0:.1f}")
    console.print(t)
    if s["cycles"]:
        c = Table(title=f"{len(s['cycles'])} squat cycle(s) (knee-flexion peaks)")
        for col in ("cycle", "start s", "end s", "duration s", "depth °"):
            c.add_column(col, justify="right")
        for cy in s["cycles"]:
            c.add_row(str(cy["index"]), f"{cy['start']:.2f}", f"{cy['end']:.2f}",
                      f"{cy['duration']:.2f}", f"{cy['depth_deg']:.1f}")
        console.print(c)
    else:
        console.print("no squat cycle found (no knee-flexion peak of motion.min_depth_deg): "
                      "only the whole file can be a reference")
    for note in s["notes"]:
        console.print(f"note: {note}", highlight=False, markup=False)


@motion_app.command("show", epilog="Example: exo motion show tests/data/opencap_squats1.mot --height 1.75")
@user_errors
def show(file: FileArg, config: ConfigOpt = Path("configs/paper.yaml"), mass: MassOpt = None,
         height: HeightOpt = None, units: UnitsOpt = None, coordinates: CoordinatesOpt = None,
         side: SideOpt = None, step: StepOpt = None, set_: SetOpt = None,
         old_model: OldModelOpt = None) -> None:
    """Read, check and convert a motion file; print exo's angles, the squat cycles, the
    notes (nothing is written)."""
    _renamed(old_model)
    cfg = _load(config, set_, mass, height, units, coordinates, side, step)
    from stages.motion import load, summary

    b = cfg.simulate.body
    rec = load(cfg, file, b.height, cfg.simulate.control_step)
    print_summary(summary(rec, b.mass, b.height))


@motion_app.command("import", epilog=f"Example: {MOTION.example}")
@user_errors
def import_(file: FileArg, config: ConfigOpt = Path("configs/paper.yaml"), mass: MassOpt = None,
            height: HeightOpt = None, units: UnitsOpt = None, coordinates: CoordinatesOpt = None,
            side: SideOpt = None, step: StepOpt = None, force: ForceOpt = False,
            set_: SetOpt = None, old_model: OldModelOpt = None) -> None:
    """Check and convert a motion file into a reference artifact (reference.h5, reference.mot,
    summary.json)."""
    _renamed(old_model)
    cfg = _load(config, set_, mass, height, units, coordinates, side, step)
    from exo_cli.render import print_outcome
    from stages.motion import run

    b = cfg.simulate.body
    folder, manifest, info = run(cfg, file, height=b.height, mass=b.mass,
                                 step=cfg.simulate.control_step, force=force)
    print_outcome(folder, manifest, lambda: print_summary(info),
                  files="reference.h5, reference.mot, summary.json")
    cyc = ":1" if info["cycles"] else ""
    extra = [f"--set motion.{k}={v}" for k, v, d in (("side", cfg.motion.side, "r"),
                                                      ("units", cfg.motion.units, None),
                                                      ("model", cfg.motion.model, "auto"))
             if v != d]
    extra += [f"--config {config}"] if config != Path("configs/paper.yaml") else []
    console.print(f"next: exo simulate --reference {file}{cyc} --mass {b.mass:g} "
                  f"--height {b.height:g} " + " ".join(extra), highlight=False, markup=False)
