"""The ``exo`` commands: parse options, check input, run a stage, print its summary.

Each command imports its stage where it runs it: the stages together take about 1 s to
import (CasADi, SciPy, h5py), which ``exo -h`` and every other command should not pay.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from exo.config.registry import help_line
from exo.core.errors import ExoError, Hint
from exo_cli import render
from exo_cli.errors import user_errors
from exo_cli.options import (
    ConfigOpt,
    ExecutorOpt,
    ForceOpt,
    HeightOpt,
    MassOpt,
    ModelOpt,
    SchedulerOpt,
    SetOpt,
    WorkersOpt,
    default_of,
)
from exo_cli.preflight import (
    check_fanout,
    check_motion,
    check_writable,
    check_writable_file,
    learned_model,
    load,
    prepare_kernels,
)
from exo_cli.progress import StageProgress, interruptible
from exo_cli.render import console, warn
from exo_cli.serve_commands import SERVE_COMMANDS


@user_errors
def simulate(
    config: ConfigOpt = Path("configs/paper.yaml"),
    controller: Annotated[str | None, typer.Option(metavar="NAME", help=(
        f"{help_line(none=True)} (none: the human alone); default: "
        f"{default_of('simulate.controller')}."))] = None,
    model: ModelOpt = None,
    mass: MassOpt = None,
    height: HeightOpt = None,
    cycle_time: Annotated[float | None, typer.Option(
        metavar="S", help=f"Squat cycle time, s (default: {default_of('simulate.cycle_time')}).")] = None,
    cycles: Annotated[int | None, typer.Option(
        metavar="N", help=f"Squat cycles (default: {default_of('simulate.n_cycles')}).")] = None,
    trajectory: Annotated[int | None, typer.Option(
        metavar="ID", help=f"Trajectory id (default: {default_of('simulate.trajectory')}).")] = None,
    control_step: Annotated[float | None, typer.Option(
        metavar="S", help=f"Control step, s (default: {default_of('simulate.control_step')}).")] = None,
    disturbance: Annotated[bool | None, typer.Option(
        "--disturbance/--no-disturbance", metavar="",
        help=f"Apply the config's disturbance (default: {default_of('simulate.disturbance')}).")] = None,
    disturbance_scale: Annotated[float | None, typer.Option(
        metavar="X", help="Factor on the disturbance amplitudes (default 1).")] = None,
    disturbance_phase: Annotated[float | None, typer.Option(
        metavar="RAD", help="Added to every disturbance phase, rad (default 0).")] = None,
    offset: Annotated[str | None, typer.Option(metavar="A,K,H", help=(
        "The exoskeleton's initial angles minus the human's, degrees (ankle,knee,hip)."))] = None,
    world_tag: Annotated[str | None, typer.Option(
        metavar="TAG", help="With a world: which draw of it this run meets.")] = None,
    reference: Annotated[str | None, typer.Option(
        metavar="FILE[:CYCLE]", help=("A recorded squat (.mot, .sto, .csv; a cycle of `exo motion "
                                      "show`) instead of --trajectory; its duration replaces "
                                      "--cycle-time and --cycles."))] = None,
    person: Annotated[Path | None, typer.Option(
        metavar="FILE", help=("A person file of `exo calibrate`: T_intd from the calibrated "
                              "person (a world only)."))] = None,
    mot: Annotated[Path | None, typer.Option(
        metavar="FILE", help="Also write the run as an OpenSim .mot here.")] = None,
    animate: Annotated[Path | None, typer.Option(
        metavar="FILE", help=("Also draw the squat as an animation here: .gif, or .mp4 with "
                              "ffmpeg on PATH (docs/animation.md)."))] = None,
    animate_fps: Annotated[float, typer.Option(
        metavar="N", help="The animation's frames per second.")] = 20.0,
    animate_window: Annotated[str | None, typer.Option(
        metavar="T0:T1", help="Animate only this time window, s (0:4, 2:; default: the run).")] = None,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Run one closed-loop case; write run.h5, run.mot, figure.png and summary.json."""
    overrides = list(set_ or [])
    for key, val in (("controller", controller), ("body.mass", mass), ("body.height", height),
                     ("cycle_time", cycle_time), ("n_cycles", cycles),
                     ("trajectory", trajectory), ("disturbance", disturbance),
                     ("disturbance_scale", disturbance_scale),
                     ("disturbance_phase", disturbance_phase), ("world_tag", world_tag),
                     ("reference", reference)):
        if val is not None:
            overrides.append(f"simulate.{key}={json.dumps(val)}")
    if offset is not None:
        overrides.append(f"simulate.initial_offset_deg=[{offset}]")
    if person is not None:
        overrides.append(f"simulate.person={json.dumps(str(person.resolve()))}")
    if control_step is not None:
        overrides.append(f"simulate.control_step={control_step}")
    if reference is not None and (trajectory, cycle_time, cycles) != (None, None, None):
        raise ExoError("--reference: a recorded squat sets its own timing; leave out "
                       "--trajectory, --cycle-time and --cycles")
    if mot is not None:
        check_writable_file(mot, ".mot")
    if animate is not None:
        from exo.report import animation

        animation.check_target(animate)
        animation.check_fps(animate_fps)
        window = animation.parse_window(animate_window)
    cfg = load(config, overrides)
    from exo.config.names import LEARNED
    from stages import simulate as stage

    check_motion(cfg, ("simulate",))

    if cfg.simulate.controller in LEARNED:  # e.g. a --set robot.masses=…: the nearest model
        model = learned_model(cfg, config, overrides, model)
    prepare_kernels(cfg)
    warn(stage.preflight(cfg))
    with console.status("simulating (first use compiles the NMPC kernels, ~1 min)..."):
        folder, m = stage.run(cfg, force=force, model=model)
    render.print_outcome(folder, m, lambda: render.print_simulation(
        json.loads((folder / "summary.json").read_text())))
    console.print(f"figure: {folder / 'figure.png'}", highlight=False, soft_wrap=True)
    if mot is not None:
        import shutil

        shutil.copyfile(folder / "run.mot", mot)
        console.print(f"OpenSim motion: {mot}", highlight=False)
    if animate is not None:
        _animate(cfg, folder, animate, animate_fps, window)


def _animate(cfg, folder: Path, path: Path, fps: float, window) -> None:
    """``simulate --animate``: the run's scene drawn to ``path``, timed."""
    import time

    from exo.config.names import CONTROLLER_LABELS
    from exo.report import animation
    from exo.sim.h5io import read_group

    c = cfg.simulate
    t0 = time.perf_counter()
    human, robot = animation.chain_lengths(c.body.height, cfg.robot.lengths)
    title = (f"{CONTROLLER_LABELS[c.controller]}: {c.body.mass:g} kg / {c.body.height:g} m")
    with console.status("drawing the animation..."):
        scene = animation.scene(read_group(folder / "run.h5", "robot"),
                                read_group(folder / "run.h5", "alone"), human, robot,
                                c.body.height, fps=fps, window=window, title=title)
        frames = animation.write_animation(scene, path)
    console.print(f"animation: {path} ({frames} frames at {fps:g} fps, "
                  f"{time.perf_counter() - t0:.1f} s)", highlight=False)


def model_args(cfg, model: Path, own: bool) -> tuple[str, ...]:
    """``--model FOLDER`` for a hint's command, unless ``model`` is the config's own (the
    command then finds it itself)."""
    from exo.pipeline.keys import model_folder

    if own:
        try:
            if model_folder(cfg).resolve() == Path(model).resolve():
                return ()
        except ExoError:
            pass
    return ("--model", str(model))


@user_errors
def bench(
    config: ConfigOpt = Path("configs/paper.yaml"),
    steps: Annotated[int, typer.Option(metavar="N", help="Minimum closed-loop steps.")] = 1000,
    ipopt_samples: Annotated[int, typer.Option(metavar="N", help="States re-solved by IPOPT.")] = 200,
    json_out: Annotated[Path | None, typer.Option(
        "--json", metavar="FILE", help="Also write figures here.")] = None,
    only: Annotated[str | None, typer.Option(
        metavar="PART",
        help="nmpc | loop | world | gen-data | train | motion | serve (default: all).")] = None,
    serve_seconds: Annotated[float, typer.Option(
        metavar="S", help="serve: seconds of each fixed-rate exchange (4 of them).")] = 60.0,
    set_: SetOpt = None,
) -> None:
    """Print speed figures: NMPC µs per step beside IPOPT, every controller's step and the
    loop's cost in the compiled and the Python loop, what the world costs a step, gen-data
    samples/s (one worker and all), training and inference, importing a motion file."""
    if only not in (None, "nmpc", "loop", "world", "gen-data", "train", "motion", "serve"):
        raise ExoError("--only: must be nmpc, loop, world, gen-data, train, motion or serve "
                       f"(got {only!r})")
    if not serve_seconds > 0:
        raise ExoError(f"--serve-seconds: must be > 0 (got {serve_seconds:g})")
    if steps < 1 or ipopt_samples < 1:
        raise ExoError(f"--steps and --ipopt-samples: must be at least 1 (got {steps}, {ipopt_samples})")
    cfg = load(config, list(set_ or []))
    from stages.bench import (
        gen_data_bench,
        loop_bench,
        motion_bench,
        nmpc_bench,
        speed_goals,
        train_bench,
        world_bench,
    )

    figures: dict = {}
    if only in (None, "nmpc"):
        with console.status("benchmarking the NMPC..."):
            figures["nmpc"] = nmpc_bench(cfg, steps, ipopt_samples)
        render.print_nmpc_bench(figures["nmpc"])
    if only in (None, "loop"):
        with console.status("benchmarking every controller in the compiled and the Python loop..."):
            figures["loop"] = loop_bench(cfg)
        render.print_loop_bench(figures["loop"])
    if only in (None, "world"):
        with console.status("benchmarking the world's sensing, actuation and aware NMPC..."):
            figures["world"] = world_bench(cfg)
        render.print_world_bench(figures["world"])
    if only in (None, "gen-data"):
        with console.status("benchmarking gen-data on a fixed slice..."):
            figures["gen_data"] = gen_data_bench(cfg)
        render.print_gen_bench(figures["gen_data"])
    if only in (None, "train"):
        with console.status("benchmarking training epochs and inference..."):
            figures["train"] = train_bench(cfg)
        render.print_train_bench(figures["train"])
    if only in (None, "motion"):
        figures["motion"] = motion_bench(cfg)
        console.print(f"motion import: {figures['motion']['rows']} rows × "
                      f"{figures['motion']['columns']} columns, time included ({figures['motion']['file']}): "
                      f"median {figures['motion']['median_s'] * 1e3:.0f} ms, max "
                      f"{figures['motion']['max_s'] * 1e3:.0f} ms over {figures['motion']['repeats']} "
                      "(read, check, convert, filter, spline, segment; goal ≤ 1 s)", highlight=False)
    if only in (None, "serve"):
        from exo_cli.serve_commands import print_serve_bench
        from stages.bench import serve_bench

        with console.status(f"serving the controller over UDP ({4 * serve_seconds:g} s of exchanges)..."):
            figures["serve"] = serve_bench(cfg, serve_seconds)
        print_serve_bench(figures["serve"])
    from exo.core.machine import cpu_model

    render.print_speed_goals(speed_goals(figures), cpu_model())
    if json_out:
        json_out.write_text(json.dumps(figures, indent=2))


@user_errors
def gen_data(
    config: ConfigOpt = Path("configs/paper.yaml"),
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    scheduler: SchedulerOpt = None,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Generate the NMPC closed-loop dataset (plan, parallel rollouts, resumable)."""
    from exo.data.plan import check_plan, plan
    from stages import gen_data as stage

    check_fanout(workers, executor, scheduler)
    cfg = load(config, list(set_ or []))
    check_motion(cfg, ("dataset",))
    specs = plan(cfg)
    check_plan(specs)
    check_writable("gen-data")
    render.print_plan(specs)

    def before_rollouts():  # after every input check and the cache lookup
        prepare_kernels(cfg)
        warn(stage.preflight(cfg, specs))

    bar = StageProgress(on_first_start=before_rollouts)
    folder, m = interruptible(bar, "finished rollouts are", lambda: stage.run(
        cfg, workers=workers, executor=executor, scheduler=scheduler, force=force,
        progress=bar))
    render.print_outcome(folder, m, lambda: render.print_gen_data(m),
                         "same resolved config, files verified; --force rebuilds")


@user_errors
def train(
    config: ConfigOpt = Path("configs/paper.yaml"),
    dataset: Annotated[Path | None, typer.Option(metavar="FILE",
        help="dataset.h5 (default: the gen-data artifact of this config).")] = None,
    device: Annotated[str, typer.Option(metavar="NAME", help="cpu | cuda | auto.")] = "cpu",
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Train the NMPC-imitating network (Rprop full-batch by default, as the paper)."""
    from exo.pipeline.keys import dataset_path
    from stages import train as stage

    cfg = load(config, list(set_ or []))
    dataset = dataset or dataset_path(cfg)
    stage.check_inputs(cfg, dataset, device)  # before the progress bar
    bar = StageProgress()
    folder, m = interruptible(bar, "the last checkpoint is", lambda: stage.run(
        cfg, dataset=dataset, device=device, force=force, progress=bar))
    render.print_outcome(folder, m, lambda: render.print_training(m),
                         "same config and dataset; --force retrains")


@user_errors
def dagger(
    config: ConfigOpt = Path("configs/population.yaml"),
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    scheduler: SchedulerOpt = None,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """DAgger rounds: the learned controller drives, the NMPC labels its states, retrain."""
    from exo.net.policy import load_policy
    from exo.pipeline.keys import base_model_folder, dataset_path
    from stages import dagger as stage

    check_fanout(workers, executor, scheduler)
    cfg = load(config, list(set_ or []))
    if cfg.dagger.rounds < 1:
        raise ExoError(f"dagger.rounds: 0 in {config}; set it (e.g. --set dagger.rounds=2) or "
                       "use configs/population.yaml")
    model = base_model_folder(cfg)
    load_policy(model, cfg)  # input set and architecture checked before any work
    check_writable("dagger-round")
    prepare_kernels(cfg)
    bar = StageProgress()
    folder, m = interruptible(bar, "finished rollouts, checkpoints and population tasks are",
                              lambda: stage.run(cfg, dataset=dataset_path(cfg), model=model,
                                                workers=workers, executor=executor,
                                                scheduler=scheduler, force=force, progress=bar))

    def show():
        render.print_dagger(stage.read_summary(folder))
        console.print(f"final model: {m['final_model']}")

    render.print_outcome(folder, m, show)


@user_errors
def evaluate(
    config: ConfigOpt = Path("configs/paper.yaml"),
    model: ModelOpt = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    scheduler: SchedulerOpt = None,
    only: Annotated[str | None, typer.Option(metavar="PART", help=(
        "unseen | population: run that part alone (the report needs both; default: both)."))] = None,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Run the unseen case for every controller, then the population (SPEC §9)."""
    from exo.net.policy import load_policy
    from stages import evaluate as stage

    check_fanout(workers, executor, scheduler)
    if only not in stage.ONLY:
        raise ExoError(f"--only: must be unseen or population (got {only!r})")
    cfg = load(config, list(set_ or []))
    if only != "population":
        check_motion(cfg, ("evaluation",))
        render.note_recorded(cfg)
    if stage.needs_model(cfg, only):  # no learned controller in the parts run: no model
        model = learned_model(cfg, config, list(set_ or []), model)
        load_policy(model, cfg)  # input set and architecture checked before any work
    prepare_kernels(cfg)
    warn(stage.preflight(cfg))
    bar = StageProgress()
    folder, manifest = interruptible(bar, "finished population tasks are", lambda: stage.run(
        cfg, model=model, force=force, workers=workers, executor=executor, scheduler=scheduler,
        only=only, progress=bar))
    render.print_outcome(folder, manifest, lambda: render.print_evaluation(stage.read_metrics(folder)))


@user_errors
def certify(
    config: ConfigOpt = Path("configs/paper.yaml"),
    controller: Annotated[list[str] | None, typer.Option(metavar="NAME", help=(
        f"{help_line()}: certify this controller (repeatable; all on "
        f"the same draws); default: {default_of('certify.controllers')}."))] = None,
    model: ModelOpt = None,
    epsilon: Annotated[float | None, typer.Option(
        metavar="EPS",
        help=f"Claim P(within bounds) ≥ 1 − EPS (default: {default_of('certify.epsilon')}).")] = None,
    confidence: Annotated[float | None, typer.Option(
        metavar="C", help=f"At confidence C = 1 − δ (default: {default_of('certify.confidence')}).")] = None,
    until_certified: Annotated[bool, typer.Option(
        "--until-certified", metavar="",
        help="Draw more runs after failures, up to certify.max_runs (a sequential design).")] = False,
    max_runs: Annotated[int | None, typer.Option(
        metavar="N",
        help=f"The most runs --until-certified draws (default: {default_of('certify.max_runs')}).")] = None,
    seed: Annotated[int | None, typer.Option(
        metavar="N", help=f"Draws' seed (default: {default_of('certify.seed')}).")] = None,
    workers: WorkersOpt = None,
    executor: ExecutorOpt = "local",
    scheduler: SchedulerOpt = None,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Certify controllers on i.i.d. draws: P(within bounds) ≥ 1 − ε at confidence 1 − δ."""
    from exo.config.names import LEARNED
    from exo.net.policy import load_policy
    from stages import certify as stage

    check_fanout(workers, executor, scheduler)
    user_sets = list(set_ or [])
    overrides = list(user_sets)
    for key, val in (("controllers", controller), ("epsilon", epsilon),
                     ("confidence", confidence), ("max_runs", max_runs), ("seed", seed)):
        if val is not None:
            overrides.append(f"certify.{key}={json.dumps(val)}")
    cfg = load(config, overrides)
    design = stage.design_of(cfg, until_certified)  # ε, δ, the cap: before any work
    if set(cfg.certify.controllers) & set(LEARNED):
        model = learned_model(cfg, config, user_sets, model)
        load_policy(model, cfg)  # input set and architecture checked before any work
    else:
        model = None
    check_writable("certify")
    prepare_kernels(cfg)
    console.print(f"certify: {', '.join(cfg.certify.controllers)} on "
                  f"{'up to ' if design.kind == 'sequential' else ''}{design.looks[-1]} draws "
                  f"(ε = {cfg.certify.epsilon:g}, δ = {1 - cfg.certify.confidence:g})")
    config_args = ["--config", str(config)] + [a for s in user_sets
                                               if not s.startswith("certify.")
                                               for a in ("--set", s)]
    bar = StageProgress()
    folder, m = interruptible(bar, "finished runs are", lambda: stage.run(
        cfg, model=model, until_certified=until_certified, config_args=config_args,
        workers=workers, executor=executor, scheduler=scheduler, force=force, progress=bar))
    render.print_outcome(folder, m, lambda: render.print_certificate(
        stage.read_certificate(folder)), files="certificate.json, runs.json")


@user_errors
def report(
    config: ConfigOpt = Path("configs/paper.yaml"),
    model: ModelOpt = None,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Write report.md/.html and the paper's figures from the artifacts (no simulation)."""
    from exo.pipeline.keys import (
        certify_folders,
        dagger_folder,
        dataset_path,
        evaluate_folder,
        require,
    )
    from stages import report as stage

    cfg = load(config, list(set_ or []))
    own = model is None
    model = learned_model(cfg, config, list(set_ or []), model)
    require(Path(model) / "history.json", "train")
    try:
        ev = evaluate_folder(cfg, Path(model))
    except ExoError as exc:  # the evaluate to run is of this very model
        raise ExoError(exc.message, hint=Hint("evaluate", args=model_args(cfg, model, own))) from None
    dagger = dagger_folder(cfg) if cfg.dagger.rounds > 0 else None
    folder, m = stage.run(cfg, train_folder=Path(model), evaluate_folder=ev,
                          dagger_folder=dagger, dataset=dataset_path(cfg),
                          certify_folders=certify_folders(cfg, Path(model)), force=force)
    render.print_outcome(folder, m, lambda: render.print_report(
        json.loads((folder / "table.json").read_text())), files="report.md, report.html")


@user_errors
def export(
    config: ConfigOpt = Path("configs/paper.yaml"),
    model: ModelOpt = None,
    precision: Annotated[str, typer.Option(metavar="TYPE", help="float32 | float64.")] = "float32",
    fmt: Annotated[str, typer.Option("--format", metavar="FORMAT", help=(
        "c (C99 source, no extra) | onnx (needs pip install 'exo\\[export]': onnx, and "
        "onnxruntime for --verify) | all."))] = "all",
    out: Annotated[Path | None, typer.Option(
        metavar="DIR", help="Write here instead of artifacts/export/<hash>/.")] = None,
    verify: Annotated[bool, typer.Option(
        "--verify", metavar="", help=("Compile, replay the unseen case of `exo evaluate` (a full "
                                      "one, or `--only unseen`: seconds), time the step."))] = False,
    with_server: Annotated[bool, typer.Option(
        "--with-server", metavar="", help=("Also write exo_server.c: a C99 main serving the "
                                           "controller over UDP (docs/deploy.md, exo serve)."))] = False,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Export the hybrid controller as dependency-free C99 (header + source); --verify proves it."""
    from stages import export as stage

    stage.check_options(precision, fmt, with_server)  # before the model is looked up
    cfg = load(config, list(set_ or []))
    own = model is None
    model = learned_model(cfg, config, list(set_ or []), model)
    results = None
    if verify:
        try:  # the unseen case alone is enough (`exo evaluate --only unseen`, or a full one)
            results = stage.unseen_results(cfg, Path(model))
        except ExoError as exc:
            raise ExoError(exc.message, argument=exc.argument, hint=Hint("evaluate", args=(
                "--only", "unseen", *model_args(cfg, model, own)))) from None
    folder, m = stage.run(cfg, model=model, precision=precision, verify=verify, results=results,
                          out=out, force=force, fmt=fmt, with_server=with_server)
    files = [p.name for p in sorted(folder.iterdir()) if p.suffix in (".h", ".c", ".onnx")]
    render.print_outcome(folder, m, lambda: render.print_export(m, precision),
                         files=", ".join(files))


@user_errors
def crosscheck(
    config: ConfigOpt = Path("configs/paper.yaml"),
    engine: Annotated[str, typer.Option(
        metavar="NAME", help="mujoco (pip install 'exo\\[mujoco]').")] = "mujoco",
    run: Annotated[Path | None, typer.Option(metavar="FOLDER", help=(
        "An `exo simulate` artifact to check (its own recorded config is used); default: "
        "simulate --config's case with the options below first."))] = None,
    every: Annotated[int, typer.Option(
        metavar="K", help="The one-step check from every K-th recorded state.")] = 1,
    closed_loop: Annotated[bool, typer.Option(
        "--closed-loop/--no-closed-loop", metavar="",
        help="Also run the run's controller with the plant stepping in MuJoCo.")] = True,
    controller: Annotated[str | None, typer.Option(
        metavar="NAME", help="As exo simulate's (not none: the check needs the robot).")] = None,
    model: ModelOpt = None,
    mass: Annotated[float | None, typer.Option(metavar="KG", help="Body mass, kg.")] = None,
    height: Annotated[float | None, typer.Option(metavar="M", help="Body height, m.")] = None,
    cycle_time: Annotated[float | None, typer.Option(metavar="S", help="Squat cycle time, s.")] = None,
    cycles: Annotated[int | None, typer.Option(metavar="N", help="Squat cycles.")] = None,
    trajectory: Annotated[int | None, typer.Option(metavar="ID", help="Trajectory id.")] = None,
    control_step: Annotated[float | None, typer.Option(metavar="S", help="Control step, s.")] = None,
    disturbance: Annotated[bool | None, typer.Option(
        "--disturbance/--no-disturbance", metavar="", help="Apply the config's disturbance.")] = None,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Check exo's coupled plant in another engine (MuJoCo): the model read back, G and M,
    one control step from recorded states, and a closed loop (docs/crosscheck.md)."""
    if engine not in ("mujoco",):
        raise ExoError(f"engine: must be mujoco (got {engine!r})", argument="engine")
    if every < 1:
        raise ExoError(f"every: must be at least 1 (got {every})", argument="every")
    from exo.sim.mjcf import require_mujoco

    require_mujoco()  # one line naming the extra, before any work
    case_options = (("controller", controller), ("body.mass", mass), ("body.height", height),
                    ("cycle_time", cycle_time), ("n_cycles", cycles), ("trajectory", trajectory),
                    ("disturbance", disturbance), ("control_step", control_step))
    from stages import crosscheck as stage

    if run is not None:
        if any(v is not None for _, v in case_options) or set_:
            raise ExoError("run: the run sets its own case and config; leave out the case "
                           "options and --set", argument="run")
    else:
        overrides = list(set_ or []) + [f"simulate.{k}={json.dumps(v)}"
                                        for k, v in case_options if v is not None]
        cfg = load(config, overrides)
        if cfg.simulate.controller == "none":
            raise ExoError("controller: none is the human alone; the cross-check needs the "
                           "robot (nmpc, hybrid, ...)", argument="controller")
        from exo.config.names import LEARNED
        from stages import simulate as sim

        if cfg.simulate.controller in LEARNED:
            model = learned_model(cfg, config, overrides, model)
        prepare_kernels(cfg)
        with console.status("simulating the case in exo..."):
            run, _ = sim.run(cfg, model=model)
    with console.status("cross-checking the plant in MuJoCo..."):
        folder, m = stage.run(run, every=every, closed_loop=closed_loop, model=model, force=force)
    figures = stage.read_figures(folder)
    render.print_outcome(folder, m, lambda: render.print_crosscheck(figures),
                         files="model.xml, crosscheck.json")
    if not figures["within_tolerance"]:
        raise typer.Exit(1)


@user_errors
def calibrate(
    config: ConfigOpt = Path("configs/realistic.yaml"),
    mass: MassOpt = None,
    height: HeightOpt = None,
    poses: Annotated[int | None, typer.Option(
        metavar="N", help=f"Static poses (default: {default_of('calibration.poses')}).")] = None,
    cycle_time: Annotated[float | None, typer.Option(metavar="S", help="Squat cycle time, s.")] = None,
    cycles: Annotated[int | None, typer.Option(metavar="N", help="Squat cycles.")] = None,
    trajectory: Annotated[int | None, typer.Option(
        metavar="ID", help="Trajectory id: the squat whose postures the poses come from.")] = None,
    control_step: Annotated[float | None, typer.Option(metavar="S", help="Control step, s.")] = None,
    disturbance: Annotated[bool | None, typer.Option(
        "--disturbance/--no-disturbance", metavar="", help="As exo simulate's.")] = None,
    world_tag: Annotated[str | None, typer.Option(
        metavar="TAG", help="With a world: which draw of it (as exo simulate's).")] = None,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Identify the wearer's gravity from static poses with the person relaxed: base
    parameters, sensor bias and cuff gains, passive and strap stiffness; writes person.json
    for `exo simulate --person` with the same case options (in a world, the same draw:
    the same session) (docs/calibration.md)."""
    overrides = list(set_ or [])
    for key, val in (("simulate.body.mass", mass), ("simulate.body.height", height),
                     ("calibration.poses", poses), ("simulate.trajectory", trajectory),
                     ("simulate.cycle_time", cycle_time), ("simulate.n_cycles", cycles),
                     ("simulate.control_step", control_step),
                     ("simulate.disturbance", disturbance), ("simulate.world_tag", world_tag)):
        if val is not None:
            overrides.append(f"{key}={json.dumps(val)}")
    cfg = load(config, overrides)
    from stages import calibrate as stage

    with console.status("calibrating..."):
        folder, m, person = stage.run(cfg, force=force)
    render.print_outcome(folder, m, lambda: render.print_calibration(person), files="person.json")


COMMANDS = {"gen-data": gen_data, "train": train, "dagger": dagger, "evaluate": evaluate,
            "certify": certify, "report": report, "export": export, "simulate": simulate, "bench": bench,
            "crosscheck": crosscheck, "calibrate": calibrate, **SERVE_COMMANDS}
"""Every command by its name on the command line, in the order ``exo -h`` lists them."""
