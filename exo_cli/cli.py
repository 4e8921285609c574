"""The ``exo`` command line: the only module that talks to the terminal."""

from __future__ import annotations

import functools
import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from exo.errors import ExoError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Hybrid NMPC-DNN-PI exoskeleton toolkit (squats).")
console = Console()
err_console = Console(stderr=True)

ConfigOpt = Annotated[Path, typer.Option("--config", "-c", help="YAML config file.")]
SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", help="Dotted override KEY=VALUE, e.g. nmpc.du_max=4 (repeatable).")]


def user_errors(fn):
    """Turn input errors into one red line each on stderr and exit code 2, no traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except ExoError as exc:
            for line in exc.lines():
                err_console.print(f"[red]error:[/red] {line}", highlight=False, soft_wrap=True)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            err_console.print("[yellow]interrupted[/yellow]")
            raise typer.Exit(130) from None

    return wrapper


def _load(config: Path, overrides: list[str]):
    from exo.config import load_config

    return load_config(config, overrides)


def _fmt(v: float, nd: int = 2) -> str:
    return f"{v:.{nd}f}"


@app.command()
@user_errors
def simulate(
    config: ConfigOpt = Path("configs/paper.yaml"),
    controller: Annotated[str | None, typer.Option(help="nmpc | none (the human alone).")] = None,
    mass: Annotated[float | None, typer.Option(help="Body mass, kg.")] = None,
    height: Annotated[float | None, typer.Option(help="Body height, m.")] = None,
    cycle_time: Annotated[float | None, typer.Option(help="Squat cycle time, s.")] = None,
    cycles: Annotated[int | None, typer.Option(help="Number of squat cycles.")] = None,
    trajectory: Annotated[int | None, typer.Option(help="Trajectory id.")] = None,
    control_step: Annotated[float | None, typer.Option(help="Control step, s.")] = None,
    disturbance: Annotated[bool | None, typer.Option(
        "--disturbance/--no-disturbance", help="Apply the config's disturbance.")] = None,
    force: Annotated[bool, typer.Option(help="Recompute even if cached.")] = False,
    set_: SetOpt = None,
) -> None:
    """Run one closed-loop case; write run.h5, figure.png and summary.json."""
    overrides = list(set_ or [])
    for key, val in (("controller", controller), ("body.mass", mass), ("body.height", height),
                     ("cycle_time", cycle_time), ("n_cycles", cycles),
                     ("trajectory", trajectory), ("disturbance", disturbance)):
        if val is not None:
            overrides.append(f"simulate.{key}={json.dumps(val)}")
    if control_step is not None:
        overrides.append(f"simulation.control_step={control_step}")
    cfg = _load(config, overrides)
    from stages import simulate as stage

    with console.status("simulating (first use compiles the NMPC kernels, ~1 min)..."):
        folder = stage.run(cfg, force=force)
    summary = json.loads((folder / "summary.json").read_text())
    _print_summary(summary)
    console.print(f"artifacts: {folder}")


def _print_summary(s: dict) -> None:
    t = Table(title=f"{s['controller']} — {s['outcome']} ({s['steps']} steps)")
    t.add_column("joint")
    cols = [("rms_tracking_error", "RMS(T_int−T_intd) N·m"), ("rms_T_intd", "RMS T_intd N·m"),
            ("human_rms_torque", "human RMS N·m"), ("human_rms_torque_alone", "alone RMS N·m"),
            ("human_torque_reduction", "reduction %")]
    cols = [c for c in cols if c[0] in s]
    for _, title in cols:
        t.add_column(title, justify="right")
    for j, name in enumerate(s["joints"]):
        row = []
        for key, _ in cols:
            v = s[key][j]
            row.append(_fmt(100 * v, 1) if key == "human_torque_reduction" else _fmt(v))
        t.add_row(name, *row)
    console.print(t)
    if s.get("reason"):
        console.print(f"[red]diverged:[/red] {s['reason']}")
    if "solve_time_median_us" in s:
        console.print(f"NMPC solve ({s.get('kernels')}): median {s['solve_time_median_us']:.1f} µs, "
                      f"p95 {s['solve_time_p95_us']:.1f} µs, mean iterations "
                      f"{s['solver_iterations_mean']:.2f}, failures {s['solver_failures']}")


@app.command()
@user_errors
def bench(
    config: ConfigOpt = Path("configs/paper.yaml"),
    steps: Annotated[int, typer.Option(help="Minimum closed-loop steps.")] = 1000,
    ipopt_samples: Annotated[int, typer.Option(help="States re-solved by IPOPT.")] = 200,
    json_out: Annotated[Path | None, typer.Option("--json", help="Also write figures here.")] = None,
    set_: SetOpt = None,
) -> None:
    """Print speed figures (NMPC µs per step beside IPOPT on the same problem)."""
    cfg = _load(config, list(set_ or []))
    from stages.bench import nmpc_bench

    with console.status("benchmarking the NMPC..."):
        r = nmpc_bench(cfg, steps, ipopt_samples)
    t = Table(title=f"NMPC per control step — {r['cpu']}")
    for col in ("solver", "median µs", "p95 µs", "samples"):
        t.add_column(col, justify="right")
    t.add_row(f"Gauss–Newton SQP ({r['kernels']})", _fmt(r["gn_median_us"], 1),
              _fmt(r["gn_p95_us"], 1), str(r["steps"]))
    t.add_row("IPOPT (same problem)", _fmt(r["ipopt_median_us"], 1), _fmt(r["ipopt_p95_us"], 1),
              str(r["ipopt_samples"]))
    console.print(t)
    console.print(f"IPOPT / GN median ratio: {r['speedup_median']:.0f}×;  max |Δ first move| "
                  f"{r['max_first_move_diff_Nm']:.2e} N·m;  GN mean iterations "
                  f"{r['gn_iterations_mean']:.2f}, failures {r['gn_failures']};  controller step "
                  f"median {r['controller_step_median_us']:.1f} µs;  whole loop "
                  f"{r['loop_step_median_us']:.1f} µs/step")
    if json_out:
        json_out.write_text(json.dumps(r, indent=2))


def main() -> None:  # pragma: no cover
    sys.exit(app())
