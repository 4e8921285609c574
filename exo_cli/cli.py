"""The ``exo`` command line: the only module that talks to the terminal."""

from __future__ import annotations

import functools
import json
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from exo.errors import ExoError

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  context_settings={"help_option_names": ["-h", "--help"]},
                  help="Hybrid NMPC-DNN-PI exoskeleton toolkit (squats). The pipeline: "
                       "gen-data → train → evaluate → report; `make reproduce` runs it on "
                       "configs/paper.yaml, `make population` adds dagger after train on "
                       "configs/population.yaml.")
console = Console()
err_console = Console(stderr=True)

ConfigOpt = Annotated[Path, typer.Option("--config", "-c", metavar="FILE", help="YAML config file.")]
ModelOpt = Annotated[Path | None, typer.Option(
    metavar="FOLDER", help="Model folder from `exo train` (default: this config's).")]
WorkersOpt = Annotated[int | None, typer.Option(
    metavar="N", help="Worker processes (default: one per core).")]
SetOpt = Annotated[list[str] | None, typer.Option(
    "--set", metavar="KEY=VALUE", help="Dotted override, e.g. nmpc.du_max=4 (repeatable).")]


def _version(value: bool) -> None:
    if value:
        from exo import __version__

        console.print(f"exo {__version__}")
        raise typer.Exit()


@app.callback()
def main_options(
    version: Annotated[bool, typer.Option("--version", metavar="", callback=_version, is_eager=True,
                                          help="Print the version and exit.")] = False,
) -> None:
    """Hybrid NMPC-DNN-PI exoskeleton toolkit (squats)."""


def user_errors(fn):
    """Turn input errors into one red line each on stderr and exit code 2, no traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except ExoError as exc:
            # library messages say `--config CONFIG`: name the file this command was given
            config = str(kwargs.get("config", "CONFIG"))
            for line in exc.lines():
                line = line.replace("--config CONFIG", f"--config {config}")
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


@user_errors
def simulate(
    config: ConfigOpt = Path("configs/paper.yaml"),
    controller: Annotated[str | None, typer.Option(
        metavar="NAME", help="nmpc | none (the human alone); default: simulate.controller.")] = None,
    mass: Annotated[float | None, typer.Option(
        metavar="KG", help="Body mass, kg (default: simulate.body.mass).")] = None,
    height: Annotated[float | None, typer.Option(
        metavar="M", help="Body height, m (default: simulate.body.height).")] = None,
    cycle_time: Annotated[float | None, typer.Option(
        metavar="S", help="Squat cycle time, s (default: simulate.cycle_time).")] = None,
    cycles: Annotated[int | None, typer.Option(
        metavar="N", help="Squat cycles (default: simulate.n_cycles).")] = None,
    trajectory: Annotated[int | None, typer.Option(
        metavar="ID", help="Trajectory id (default: simulate.trajectory).")] = None,
    control_step: Annotated[float | None, typer.Option(
        metavar="S", help="Control step, s (default: simulate.control_step).")] = None,
    disturbance: Annotated[bool | None, typer.Option(
        "--disturbance/--no-disturbance", metavar="", help="Apply the config's disturbance.")] = None,
    force: Annotated[bool, typer.Option("--force", metavar="", help="Recompute even if cached.")] = False,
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
        overrides.append(f"simulate.control_step={control_step}")
    cfg = _load(config, overrides)
    from stages import simulate as stage

    _prepare_kernels(cfg)
    _warn(stage.preflight(cfg))
    with console.status("simulating (first use compiles the NMPC kernels, ~1 min)..."):
        folder, _ = stage.run(cfg, force=force)
    summary = json.loads((folder / "summary.json").read_text())
    _print_summary(summary)
    console.print(f"artifacts: {folder}")


def _print_summary(s: dict) -> None:
    t = Table(title=f"{s['controller']} — {s['outcome']} ({s['steps']} steps)")
    t.add_column("joint")
    cols = [("rms_tracking_error", "RMS(T_int−T_intd) N·m"), ("rms_T_intd", "RMS T_intd N·m"),
            ("human_rms_torque", "human RMS N·m"), ("human_rms_torque_alone", "alone RMS N·m"),
            ("human_torque_reduction_pct", "reduction %")]
    cols = [c for c in cols if c[0] in s]
    for _, title in cols:
        t.add_column(title, justify="right")
    for j, name in enumerate(s["joints"]):
        row = []
        for key, _ in cols:
            v = s[key][j]
            row.append(_fmt(v, 1) if key == "human_torque_reduction_pct" else _fmt(v))
        t.add_row(name, *row)
    console.print(t)
    if s.get("reason"):
        console.print(f"[red]diverged:[/red] {s['reason']}")
    if "solve_time_median_us" in s:
        console.print(f"NMPC solve ({s.get('kernels')}): median {s['solve_time_median_us']:.1f} µs, "
                      f"p95 {s['solve_time_p95_us']:.1f} µs, mean iterations "
                      f"{s['solver_iterations_mean']:.2f}, failures {s['solver_failures']}")


@user_errors
def bench(
    config: ConfigOpt = Path("configs/paper.yaml"),
    steps: Annotated[int, typer.Option(metavar="N", help="Minimum closed-loop steps.")] = 1000,
    ipopt_samples: Annotated[int, typer.Option(metavar="N", help="States re-solved by IPOPT.")] = 200,
    json_out: Annotated[Path | None, typer.Option(
        "--json", metavar="FILE", help="Also write figures here.")] = None,
    only: Annotated[str | None, typer.Option(
        metavar="PART", help="nmpc | gen-data | train (default: all).")] = None,
    set_: SetOpt = None,
) -> None:
    """Print speed figures: NMPC µs per step beside IPOPT, gen-data samples/s."""
    if only not in (None, "nmpc", "gen-data", "train"):
        raise ExoError(f"--only: must be nmpc, gen-data or train (got {only!r})")
    if steps < 1 or ipopt_samples < 1:
        raise ExoError(f"--steps and --ipopt-samples: must be at least 1 (got {steps}, {ipopt_samples})")
    cfg = _load(config, list(set_ or []))
    from stages.bench import gen_data_bench, nmpc_bench, train_bench

    figures: dict = {}
    if only in (None, "nmpc"):
        with console.status("benchmarking the NMPC..."):
            figures["nmpc"] = nmpc_bench(cfg, steps, ipopt_samples)
        _print_nmpc_bench(figures["nmpc"])
    if only in (None, "gen-data"):
        with console.status("benchmarking gen-data on a fixed slice..."):
            g = figures["gen_data"] = gen_data_bench(cfg)
        console.print(f"gen-data: {g['samples']:,} samples in {g['runs']} rollouts, "
                      f"{g['workers']} workers: {g['samples_per_s']:,.0f} samples/s "
                      f"({g['generation_s']:.1f} s rollouts, {g['total_s']:.1f} s with writing)")
    if only in (None, "train"):
        with console.status("benchmarking training epochs and inference..."):
            t = figures["train"] = train_bench(cfg)
        console.print(f"train: {t['epoch_s_per_million']:.2f} s per full-batch epoch per million "
                      f"samples ({t['threads']} threads, {t['chunk_rows']}-row chunks)")
        console.print(f"inference, one sample: torch eager {t['torch_eager_us']:.1f} µs, numpy "
                      f"{t['numpy_us']:.1f} µs, hand-written C {t['compiled_c_us']:.2f} µs; whole "
                      f"hybrid controller step {t['hybrid_step_us']:.2f} µs")
        console.print(f"runtime guard (issue 9), hybrid step with it: range "
                      f"{t['hybrid_guard_range_us']:.2f} µs, Mahalanobis "
                      f"{t['hybrid_guard_mahalanobis_us']:.2f} µs (the guard costs "
                      f"{t['hybrid_guard_range_us'] - t['hybrid_step_us']:.2f} / "
                      f"{t['hybrid_guard_mahalanobis_us'] - t['hybrid_step_us']:.2f} µs)")
    if json_out:
        json_out.write_text(json.dumps(figures, indent=2))


def _print_nmpc_bench(r: dict) -> None:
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


@user_errors
def gen_data(
    config: ConfigOpt = Path("configs/paper.yaml"),
    workers: WorkersOpt = None,
    executor: Annotated[str, typer.Option(metavar="NAME", help="local | dask.")] = "local",
    scheduler: Annotated[str | None, typer.Option(metavar="ADDRESS",
        help="Dask scheduler address, e.g. tcp://host:8786 (default: a local cluster).")] = None,
    force: Annotated[bool, typer.Option("--force", metavar="", help="Rebuild even if cached.")] = False,
    set_: SetOpt = None,
) -> None:
    """Generate the NMPC closed-loop dataset (plan, parallel rollouts, resumable)."""
    from rich.progress import TextColumn

    from stages import gen_data as stage

    _check_workers(workers)
    if executor not in ("local", "dask"):
        raise ExoError(f"--executor: must be local or dask (got {executor!r})")
    if scheduler and executor != "dask":
        raise ExoError("--scheduler: only meaningful with --executor dask")
    cfg = _load(config, list(set_ or []))
    specs = stage.plan(cfg)
    stage.check_plan(specs)
    _check_writable("gen-data")
    _print_plan(specs)
    bar = _progress("rollouts", TextColumn("{task.fields[rate]}"))
    state: dict = {}

    def on_start(all_specs, done):
        _prepare_kernels(cfg)
        _warn(stage.preflight(cfg, all_specs))  # after every input check, before any rollout
        state.update(t0=time.perf_counter(), done0=done, samples0=None)
        state["task"] = bar.add_task("gen", total=len(all_specs), completed=done, rate="")
        if done:
            console.print(f"resuming: {done} of {len(all_specs)} rollouts already done")

    def progress(done, total, samples):
        if state["samples0"] is None:
            state["samples0"] = samples - 1
        dt = time.perf_counter() - state["t0"]
        rate = (samples - state["samples0"]) / dt if dt > 0 else 0.0
        bar.update(state["task"], completed=done, rate=f"{rate:,.0f} samples/s")

    folder, m = _interruptible(bar, "finished rollouts are", lambda: stage.run(
        cfg, workers=workers, executor=executor, scheduler=scheduler, force=force,
        progress=progress, on_start=on_start))
    _say_replaced(m)
    if m.get("cached"):
        console.print(f"cached: {folder} (same resolved config, files verified; --force rebuilds)")
    t = Table(title="gen-data summary")
    t.add_column("")
    t.add_column("", justify="right")
    rate = m.get("samples_per_s")
    for k, v in (("samples", f"{m['samples']:,}"), ("runs", f"{m['runs']:,}"),
                 ("solver failures (samples)", f"{m['solver_failures']:,}"),
                 ("diverged runs", str(m["diverged_runs"])),
                 ("wall time", f"{m['wall_time_s']:.1f} s"),
                 ("throughput", f"{rate:,.0f} samples/s" if rate else "-"),
                 ("content hash", m["content_hash"])):
        t.add_row(k, v)
    console.print(t)
    for run_id, reason in m.get("diverged", [])[:10]:
        console.print(f"  run {run_id} diverged: {reason}")
    console.print(f"artifacts: {folder}")


@user_errors
def train(
    config: ConfigOpt = Path("configs/paper.yaml"),
    dataset: Annotated[Path | None, typer.Option(metavar="FILE",
        help="dataset.h5 (default: the gen-data artifact of this config).")] = None,
    device: Annotated[str, typer.Option(metavar="NAME", help="cpu | cuda | auto.")] = "cpu",
    force: Annotated[bool, typer.Option("--force", metavar="", help="Retrain even if cached.")] = False,
    set_: SetOpt = None,
) -> None:
    """Train the NMPC-imitating network (Rprop full-batch by default, as the paper)."""
    from rich.progress import TextColumn

    from stages import train as stage
    from stages.locate import dataset_path

    cfg = _load(config, list(set_ or []))
    dataset = dataset or dataset_path(cfg)
    stage.resolve_device(device)
    stage.check_dataset(dataset, stage.INPUT_SETS[cfg.dnn.inputs])  # before the progress bar
    bar = _progress("epoch", TextColumn("{task.fields[info]}"))
    task = bar.add_task("train", total=cfg.dnn.epochs, info="loading data…")

    def progress(epoch, total, tr, va, dt):
        bar.update(task, completed=epoch,
                   info=f"train {tr:.4f} %  val {va:.4f} %  {dt:.1f} s/epoch")

    folder, m = _interruptible(bar, "the last checkpoint is", lambda: stage.run(
        cfg, dataset=dataset, device=device, force=force, progress=progress))
    _say_replaced(m)
    if m.get("cached"):
        console.print(f"cached: {folder} (same config and dataset; --force retrains)")
    console.print(f"train MSE {m['final_train_mse_pct']:.4f} %, validation MSE "
                  f"{m['final_val_mse_pct']:.4f} % (outputs scaled to [-1, 1]; paper: 0.070 %)"
                  f" — {m['train_samples']:,} / {m['val_samples']:,} samples, "
                  f"{m['epochs']} epochs, {m['train_wall_s']:.0f} s")
    console.print(f"artifacts: {folder}")


@user_errors
def dagger(
    config: ConfigOpt = Path("configs/population.yaml"),
    workers: WorkersOpt = None,
    force: Annotated[bool, typer.Option("--force", metavar="", help="Re-run even if cached.")] = False,
    set_: SetOpt = None,
) -> None:
    """DAgger rounds: the learned controller drives, the NMPC labels its states, retrain."""
    from rich.progress import TextColumn

    from exo.policy import load_policy
    from stages import dagger as stage
    from stages.locate import base_model_folder, dataset_path

    cfg = _load(config, list(set_ or []))
    _check_workers(workers)
    if cfg.dagger.rounds < 1:
        raise ExoError(f"dagger.rounds: 0 in {config}; set it (e.g. --set dagger.rounds=2) or "
                       "use configs/population.yaml")
    model = base_model_folder(cfg, config_path=str(config))
    load_policy(model, cfg)  # input set and architecture checked before any work
    _check_writable("dagger-round")
    _prepare_kernels(cfg)
    bar = _progress("dagger", TextColumn("{task.fields[info]}"))
    state: dict = {}

    def task(total: int, completed: int, info: str = ""):
        if state.get("total") != total or "id" not in state:
            state["id"] = bar.add_task("dagger", total=total, completed=completed, info=info)
            state["total"] = total
        bar.update(state["id"], completed=completed, info=info)

    def on_round(r, what):
        state.clear()
        console.print(f"round {r}: {what}")

    folder, m = _interruptible(bar, "finished rollouts, checkpoints and population tasks are",
                               lambda: stage.run(
        cfg, dataset=dataset_path(cfg), model=model, workers=workers, force=force,
        on_round=on_round,
        rollout_progress=lambda done, total, samples: task(total, done, f"{samples:,} samples"),
        train_progress=lambda e, total, tr, va, dt: task(total, e, f"train {tr:.4f} %  val {va:.4f} %"),
        on_population=lambda done, total: task(total, done, "population")))
    _say_replaced(m)
    if m.get("cached"):
        console.print(f"cached: {folder}")
    s = stage.read_summary(folder)
    t = Table(title=f"DAgger ({s['controller']} drives, NMPC labels)")
    for col in ("round", "samples added", "train / val MSE %", "hybrid stable / in bounds",
                "nmpc-dnn stable / in bounds"):
        t.add_column(col, justify="right")
    def cells(env: dict, name: str) -> str:
        e = env.get(name)
        return f"{e['stable_cells']} / {e['within_bounds_cells']} of {e['cells']}" if e else "-"

    for r in s["rounds"]:
        env = r.get("envelope", {})

        mse = (f"{r['final_train_mse_pct']:.4f} / {r['final_val_mse_pct']:.4f}"
               if "final_train_mse_pct" in r else "(exo train)")
        t.add_row(str(r["round"]), f"{r.get('samples', 0):,}", mse, cells(env, "hybrid"),
                  cells(env, "nmpc-dnn"))
    console.print(t)
    console.print(f"final model: {m['final_model']}")
    console.print(f"artifacts: {folder}")


@user_errors
def evaluate(
    config: ConfigOpt = Path("configs/paper.yaml"),
    model: ModelOpt = None,
    workers: WorkersOpt = None,
    force: Annotated[bool, typer.Option("--force", metavar="", help="Re-run even if cached.")] = False,
    set_: SetOpt = None,
) -> None:
    """Run the unseen case for every controller, then the population (SPEC §9)."""

    from exo.policy import load_policy
    from stages import evaluate as stage
    from stages.locate import model_folder

    cfg = _load(config, list(set_ or []))
    _check_workers(workers)
    model = model or model_folder(cfg, config_path=str(config))
    load_policy(model, cfg)  # input set and architecture checked before any work
    _prepare_kernels(cfg)
    _warn(stage.preflight(cfg))
    bar = _progress("population")
    state: dict = {}

    def on_population(done, total):
        if "task" not in state:
            state["task"] = bar.add_task("population", total=total, completed=done)
            if done:
                console.print(f"resuming: {done} of {total} population tasks already done")
        bar.update(state["task"], completed=done)

    folder, manifest = _interruptible(bar, "finished population tasks are", lambda: stage.run(
        cfg, model=model, force=force, workers=workers, progress=lambda msg: None,
        on_population=on_population))
    _say_replaced(manifest)
    if manifest.get("cached"):
        console.print(f"cached: {folder}")
    m = stage.read_metrics(folder)
    t = Table(title="unseen case: " + ", ".join(f"{k}={v}" for k, v in m["case"].items()))
    for col in ("controller", "outcome", "RMS(T_int−T_intd) a/k/h N·m", "human torque −% a/k/h",
                "step µs median"):
        t.add_column(col, justify="right")
    for name, c in m["controllers"].items():
        if name == "none":
            continue
        t.add_row(name, c["outcome"], " / ".join(f"{x:.2f}" for x in c.get("rms_tracking_error", [])),
                  " / ".join(f"{x:.1f}" for x in c.get("human_torque_reduction_pct", [])),
                  f"{c.get('step_time_median_us', float('nan')):.2f}")
    console.print(t)
    if "compute_reduction_pct" in m:
        console.print(f"compute: hybrid {m['compute_ratio']:.0f}× faster than NMPC per step "
                      f"({m['compute_reduction_pct']:.2f} % less) on {m['cpu']}")
    _print_envelope(m["population"])
    console.print(f"artifacts: {folder}")


def _print_envelope(pop: dict) -> None:
    b = pop["error_bounds"]
    t = Table(title=f"population: {len(pop['cells'])} cells, {pop['tasks']} tasks; bounds "
                    f"{b[0]:.0%} / {b[1]:.0%} / {b[2]:.0%} of RMS T_intd (a/k/h)")
    for col in ("controller", "stable cells", "within bounds", "diverged runs",
                "median worst error % a/k/h (stable cells)"):
        t.add_column(col, justify="right")
    for name, e in pop["envelope"].items():
        med = e["median_worst_relative_error"]
        t.add_row(name, f"{e['stable_cells']}/{e['cells']}", f"{e['within_bounds_cells']}/{e['cells']}",
                  f"{e['diverged_runs']}/{e['runs']}",
                  " / ".join(f"{100 * x:.1f}" for x in med) if med else "—")
    console.print(t)


def _say_replaced(manifest: dict) -> None:
    """One line when a stage rebuilt a cached artifact whose files were damaged."""
    damage = manifest.get("replaced_damaged_artifact")
    if damage and not manifest.get("cached"):
        _warn([f"the cached artifact was damaged ({'; '.join(damage)}); rebuilt it"])


def _check_workers(workers: int | None) -> None:
    from exo.parallel import resolve_workers

    if workers is not None:
        resolve_workers(workers)


def _interruptible(bar, what: str, fn):
    """Run ``fn()`` inside the progress display; Ctrl-C says what is kept and exits 130."""
    try:
        with bar:
            return fn()
    except KeyboardInterrupt:
        err_console.print(f"[yellow]interrupted:[/yellow] {what} kept; run the same command "
                          "again to resume")
        raise typer.Exit(130) from None


class _LogProgress:
    """Progress for a log (output not a terminal): one line each time another 5 % is done,
    with the counts, the fields (rate) and the elapsed time and ETA."""

    def __init__(self, label: str):
        self.label = label
        self.tasks: dict[int, dict] = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def add_task(self, _name: str, total: int, completed: int = 0, **fields) -> int:
        tid = len(self.tasks)
        self.tasks[tid] = {"total": max(total, 1), "start": completed, "next": 0.0,
                           "t0": time.perf_counter(), **fields}
        return tid

    def update(self, tid: int, completed: int, **fields) -> None:
        t = self.tasks[tid]
        t.update(fields)
        frac = completed / t["total"]
        if frac + 1e-12 < t["next"] and completed < t["total"]:
            return
        t["next"] = (int(frac * 20) + 1) / 20
        dt = time.perf_counter() - t["t0"]
        rate = (completed - t["start"]) / dt if dt > 0 else 0.0
        eta = (t["total"] - completed) / rate if rate > 0 else float("nan")
        info = " ".join(str(v) for k, v in fields.items() if v)
        console.print(f"{self.label}: {100 * frac:3.0f} % ({completed:,}/{t['total']:,}) {info} "
                      f"elapsed {_clock(dt)}, ETA {_clock(eta)}", highlight=False, soft_wrap=True)


def _clock(s: float) -> str:
    if s != s:  # nan
        return "?"
    return f"{int(s // 60)}:{int(s % 60):02d}"


def _progress(label: str, *columns):
    """A rich progress bar on a terminal, :class:`_LogProgress` lines otherwise."""
    if not console.is_terminal:
        return _LogProgress(label)
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(), *columns,
                    TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console)


def _check_writable(stage: str) -> None:
    """Fail before any output when the artifacts root cannot take this stage's folder."""
    from exo.artifacts import artifacts_root, ensure_writable

    try:
        ensure_writable(artifacts_root() / stage)
    except ExoError as exc:
        raise ExoError(f"{exc.lines()[0]}; set EXO_ARTIFACTS to a writable folder") from None


def _prepare_kernels(cfg) -> None:
    """Compile the NMPC kernels once in this process, saying so, before any worker starts
    (so compile time never counts in a stage's throughput)."""
    from exo.kernels import library_cached, load_kernels

    n = cfg.nmpc
    if n.solver == "interpreted" or library_cached(cfg.simulation.substeps, n.prediction_horizon,
                                                   n.control_horizon):
        return
    _check_writable("kernels")
    console.print("compiling NMPC kernels (first run, ~1 min)...")
    load_kernels(cfg.simulation.substeps, n.prediction_horizon, n.control_horizon, n.solver)


def _warn(lines: list[str]) -> None:
    for line in lines:
        err_console.print(f"[yellow]warning:[/yellow] {line}", highlight=False, soft_wrap=True)


@user_errors
def report(
    config: ConfigOpt = Path("configs/paper.yaml"),
    model: ModelOpt = None,
    force: Annotated[bool, typer.Option("--force", metavar="", help="Rewrite even if cached.")] = False,
    set_: SetOpt = None,
) -> None:
    """Write report.md/.html and the paper's figures from the artifacts (no simulation)."""
    from stages import report as stage
    from stages.locate import evaluate_folder, model_folder, require

    cfg = _load(config, list(set_ or []))
    model = model or model_folder(cfg, config_path=str(config))
    require(Path(model) / "history.json", f"exo train --config {config}")
    ev = evaluate_folder(cfg, Path(model), config_path=str(config))
    dagger = None
    if cfg.dagger.rounds > 0:
        from stages.locate import dagger_folder

        dagger = dagger_folder(cfg, config_path=str(config))
    folder, _ = stage.run(train_folder=Path(model), evaluate_folder=ev, dagger_folder=dagger,
                          force=force)
    table = json.loads((folder / "table.json").read_text())
    t = Table(title="paper vs this run")
    for col in table["head"]:
        t.add_column(col, justify="right")
    for row in table["rows"]:
        t.add_row(*row)
    console.print(t)
    expected = table.get("goals_expected", True)
    _print_goals("goals", table["goals"], expected)
    if table.get("population_goals"):
        _print_goals("population goals", table["population_goals"], expected)
    if not expected:
        console.print(f"(the '{table['config_name']}' config is a shrunken run: it is not "
                      "expected to meet the paper's goals; `make reproduce` runs the paper's)")
    console.print(f"report: {folder / 'report.md'} (and report.html)")


def _print_goals(title: str, rows: list, expected: bool) -> None:
    """A goals table: a miss in red where the config is meant to meet it, else in yellow."""
    t = Table(title=title)
    for col in ("goal", "measured", "met"):
        t.add_column(col)
    miss = "[red]NO[/red]" if expected else "[yellow]no[/yellow]"
    for goal, measured, ok in rows:
        t.add_row(goal, measured, "[green]yes[/green]" if ok else miss)
    console.print(t)


def _print_plan(specs) -> None:
    t = Table(title=f"plan: {len(specs):,} rollouts, {sum(s.n_samples for s in specs):,} samples")
    for col in ("run", "trajectory", "body", "cycle s", "step ms", "seed", "samples"):
        t.add_column(col, justify="right")
    shown = specs if len(specs) <= 12 else [*specs[:6], None, *specs[-5:]]
    for s in shown:
        if s is None:
            t.add_row("…", "", "", "", "", "", "")
            continue
        t.add_row(str(s.run_id), str(s.trajectory), f"{s.mass:g} kg / {s.height:g} m",
                  f"{s.cycle_time:g}", f"{s.control_step * 1e3:g}", str(s.seed), f"{s.n_samples:,}")
    console.print(t)


@user_errors
def export(
    config: ConfigOpt = Path("configs/paper.yaml"),
    model: ModelOpt = None,
    precision: Annotated[str, typer.Option(metavar="TYPE", help="float32 | float64.")] = "float32",
    fmt: Annotated[str, typer.Option("--format", metavar="FORMAT", help="c | onnx | all.")] = "all",
    out: Annotated[Path | None, typer.Option(
        metavar="DIR", help="Write here instead of artifacts/export/<hash>/.")] = None,
    verify: Annotated[bool, typer.Option(
        "--verify", metavar="", help="Compile, replay evaluate's unseen case, time the step.")] = False,
    force: Annotated[bool, typer.Option("--force", metavar="", help="Rewrite even if cached.")] = False,
    set_: SetOpt = None,
) -> None:
    """Export the hybrid controller as dependency-free C99 (header + source); --verify proves it."""
    from stages import export as stage
    from stages.locate import evaluate_folder, model_folder

    cfg = _load(config, list(set_ or []))
    model = model or model_folder(cfg, config_path=str(config))
    results = evaluate_folder(cfg, Path(model), config_path=str(config)) / "results.h5" if verify else None
    folder, m = stage.run(cfg, model=model, precision=precision, verify=verify, results=results,
                          out=out, force=force, fmt=fmt)
    if m.get("cached"):
        console.print(f"cached: {folder}")
    console.print(f"{precision}, format {m.get('format', 'c')}: "
                  f"{m['flash_bytes_weights']:,} bytes of weights, "
                  f"{m['ram_bytes_state']} + {m['ram_bytes_scratch']} bytes of state + scratch, "
                  f"{m['multiply_adds_per_step']:,} multiply-adds per step")
    v = m.get("verify", {})
    for name, r in v.get("replay", {}).items():
        console.print(f"C replay {name}: max |ΔT_R| = {r['max_abs_diff_Nm']:.3g} N·m over "
                      f"{r['steps']} steps against the evaluated controller")
    if "hybrid_step_ns" in v:
        console.print(f"C hybrid step: {v['hybrid_step_ns']:.0f} ns per call")
    for name, r in v.get("onnx", {}).items():
        console.print(f"ONNX {name} (onnxruntime): max |ΔT_R| = {r['max_abs_diff_vs_torch_Nm']:.3g} "
                      f"N·m against torch, {r['max_abs_diff_vs_evaluated_Nm']:.3g} against the "
                      f"evaluated controller, {r['steps']} steps")
    files = [p.name for p in sorted(folder.iterdir()) if p.suffix in (".h", ".c", ".onnx")]
    console.print(f"artifacts: {folder} ({', '.join(files)})")


EXAMPLES = {
    "gen-data": "exo gen-data --config configs/smoke.yaml --workers 2",
    "train": "exo train --config configs/smoke.yaml",
    "dagger": "exo dagger --config configs/population.yaml --set dagger.rounds=1",
    "evaluate": "exo evaluate --config configs/smoke.yaml --set evaluation.population.bmi=[18,35]",
    "report": "exo report --config configs/smoke.yaml",
    "simulate": "exo simulate --mass 55 --height 1.5 --cycle-time 1.75 --disturbance",
    "bench": "exo bench --config configs/paper.yaml",
    "export": "exo export --config configs/smoke.yaml --precision float64 --verify",
}
for _name, _fn in (("gen-data", gen_data), ("train", train), ("dagger", dagger),
                   ("evaluate", evaluate),
                   ("report", report), ("export", export), ("simulate", simulate),
                   ("bench", bench)):
    app.command(_name, epilog=f"Example: {EXAMPLES[_name]}")(_fn)


def _click_exceptions():
    """click's exception module as typer uses it (typer ≥ 0.25 vendors its own click)."""
    try:
        from typer._click import exceptions
    except ImportError:  # an older typer on plain click
        from click import exceptions
    return exceptions


def main(argv: list[str] | None = None) -> int:
    """The ``exo`` entry point: the typer app, with click's usage errors (an unknown option
    or command, a missing value) turned into one ``error:`` line and exit code 2 like every
    other input error."""
    ce = _click_exceptions()
    try:
        # without standalone mode click returns a command's typer.Exit code instead of exiting
        rv = app(args=argv, prog_name="exo", standalone_mode=False)
    except getattr(ce, "NoArgsIsHelpError", ()):  # `exo` alone: the help was shown
        return 0
    except ce.UsageError as exc:
        where = f" ({exc.ctx.command_path})" if getattr(exc, "ctx", None) is not None else ""
        err_console.print(f"[red]error:[/red] {exc.format_message()}{where}; see `exo -h`",
                          highlight=False, soft_wrap=True)
        return 2
    except ce.ClickException as exc:
        err_console.print(f"[red]error:[/red] {exc.format_message()}", highlight=False,
                          soft_wrap=True)
        return exc.exit_code
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        err_console.print("[yellow]interrupted[/yellow]")
        return 130
    return rv if isinstance(rv, int) else 0


def main_exit() -> None:  # the console script
    sys.exit(main())
