"""``exo serve`` and ``exo hil``: the exported controller over the wire (docs/deploy.md)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import typer

from exo.core.errors import ExoError
from exo_cli import render
from exo_cli.errors import user_errors
from exo_cli.options import ConfigOpt, ForceOpt, ModelOpt, SetOpt
from exo_cli.preflight import load, prepare_kernels
from exo_cli.render import console

PrecisionOpt = Annotated[str, typer.Option(
    metavar="TYPE", help="float64 (the simulated controller, bit for bit) | float32.")]
WatchdogOpt = Annotated[int | None, typer.Option(
    metavar="N", help="Missed sensor periods before the torque ramps to zero (default 10).")]
RampOpt = Annotated[int | None, typer.Option(
    metavar="M", help="Periods of the ramp to zero (default 25).")]
RateOpt = Annotated[float | None, typer.Option(
    metavar="HZ", help="The server's loop rate (default: 1 / evaluation.control_step).")]


def _options(rate_hz, watchdog, ramp, seconds):
    from exo.export.serve import ServerOptions

    for name, v in (("watchdog-periods", watchdog), ("ramp-periods", ramp)):
        if v is not None and v < 1:
            raise ExoError(f"{name}: must be at least 1 (got {v})", argument=name)
    if rate_hz is not None and not 0 < rate_hz <= 100_000:
        raise ExoError(f"rate-hz: must be in (0, 100000] (got {rate_hz:g})", argument="rate-hz")
    return ServerOptions(rate_hz=rate_hz, watchdog_periods=watchdog, ramp_periods=ramp,
                         max_seconds=seconds)


@user_errors
def serve(
    config: ConfigOpt = Path("configs/paper.yaml"),
    model: ModelOpt = None,
    port: Annotated[int, typer.Option(
        metavar="PORT", help="UDP port on 127.0.0.1 (0: any free one).")] = 47000,
    rate_hz: RateOpt = None,
    watchdog_periods: WatchdogOpt = None,
    ramp_periods: RampOpt = None,
    seconds: Annotated[float, typer.Option(metavar="S", help="Stop after this long.")] = 3600.0,
    precision: PrecisionOpt = "float64",
    set_: SetOpt = None,
) -> None:
    """Serve the exported controller on loopback: exo_server.c compiled with the export,
    in a fixed-rate loop speaking exo's wire protocol (Ctrl-C stops it)."""
    import tempfile

    from exo.export.serve import ServerProcess, build_server
    from exo.pipeline.keys import model_folder

    if not 0 <= port <= 65535:
        raise ExoError(f"port: must be in [0, 65535] (got {port})", argument="port")
    if not seconds > 0:
        raise ExoError(f"seconds: must be > 0 (got {seconds:g})", argument="seconds")
    opts = _options(rate_hz, watchdog_periods, ramp_periods, seconds)
    cfg = load(config, list(set_ or []))
    model = model or model_folder(cfg)
    with tempfile.TemporaryDirectory(prefix="exo-serve-") as tmp:
        with console.status("exporting and compiling the server..."):
            folder = _export(cfg, Path(model), precision)
            exe = build_server(folder, Path(tmp) / "exo_server")
        server = ServerProcess(exe, opts, port=port).start()
        r = server.ready
        console.print(f"serving {folder / 'exo_hybrid.c'} on udp://127.0.0.1:{server.port} at "
                      f"{r['rate_hz']} Hz (watchdog {r['watchdog_periods']} periods, ramp "
                      f"{r['ramp_periods']}, guard {r['guard']}); Ctrl-C stops", highlight=False)
        try:
            end = time.monotonic() + seconds + 5
            while server.proc is not None and server.proc.poll() is None and time.monotonic() < end:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        counters = server.stop()
    console.print(f"server counters: {json.dumps({k: v for k, v in counters.items() if k != 'stderr'})}",
                  highlight=False)


@user_errors
def hil(
    config: ConfigOpt = Path("configs/paper.yaml"),
    model: ModelOpt = None,
    fault: Annotated[list[str] | None, typer.Option(metavar="KIND@STEP", help=(
        "Inject a fault (repeatable): drop@K, burst@K:N, malformed@K, stale@K, version@K, "
        "kill@K:N (restarted N steps later)."))] = None,
    rate_hz: RateOpt = None,
    watchdog_periods: WatchdogOpt = None,
    ramp_periods: RampOpt = None,
    precision: PrecisionOpt = "float64",
    compare: Annotated[bool, typer.Option(
        "--compare/--no-compare", metavar="",
        help="Also run exo simulate with delay_steps: 1 and compare T_R.")] = True,
    force: ForceOpt = False,
    set_: SetOpt = None,
) -> None:
    """Run the simulate: case's plant in real time against the served controller over
    UDP on loopback; record the run like exo simulate, plus latency and deadline misses."""
    from exo.export.hil import Faults, check_rates
    from exo.pipeline.keys import model_folder
    from stages import hil as stage

    faults = Faults.parse(list(fault or []))
    opts = _options(rate_hz, watchdog_periods, ramp_periods, 3600.0)
    cfg = load(config, list(set_ or []))
    check_rates(cfg)
    model = Path(model or model_folder(cfg))
    prepare_kernels(cfg)
    export = _export(cfg, model, precision)
    with console.status("running the plant in real time against the served controller..."):
        folder, m = stage.run(cfg, model=model, export=export, force=force, faults=faults,
                              options=opts, compare=compare)
    s = json.loads((folder / "summary.json").read_text())
    render.print_outcome(folder, m, lambda: _print_hil(s), files="run.h5, summary.json")


def _export(cfg, model: Path, precision: str) -> Path:
    """The store's export of ``model`` with its server (made when missing)."""
    from stages import export

    folder, _ = export.run(cfg, model=model, precision=precision, fmt="c", with_server=True)
    return folder


def _print_hil(s: dict) -> None:
    w = s["wire"]
    rt, st = w["rtt_us"], w["controller_step_us"]
    console.print(f"{w['steps']} steps at {w['rate_hz']:g} Hz ({w['cpu']}), outcome {s['outcome']}",
                  highlight=False)
    for name, d in (("round trip", rt), ("controller step", st)):
        if d.get("n"):
            console.print(f"{name} µs: median {d['median']:.1f}, p99 {d['p99']:.1f}, p99.9 "
                          f"{d['p99_9']:.1f}, max {d['max']:.1f} ({d['n']} answers)", highlight=False)
    d = {int(k): v for k, v in w["effective_delay_steps"].items() if int(k) >= 0}
    console.print(f"deadline misses {w['deadline_misses']}, answers missing {w['answers_missing']}, "
                  f"effective delay 1 step on {d.get(1, 0)} steps, 2 on {d.get(2, 0)}, more on "
                  f"{sum(v for k, v in d.items() if k > 2)} (max {max(d, default=0)})", highlight=False)
    srv = {k: v for k, v in w["server"].items() if k != "stderr"}
    console.print(f"server {json.dumps(srv)}; plant {json.dumps(w['plant'])}", highlight=False)
    a = s.get("against_simulate")
    if a:
        console.print(f"against exo simulate with delay_steps 1: {a['bit_equal_steps']}/{a['steps']} "
                      f"steps bit-equal in T_R, max |ΔT_R| {a['max_abs_diff_Nm']:.3g} N·m (first "
                      f"deadline miss: step {a['first_deadline_miss']})", highlight=False)


def print_serve_bench(f: dict) -> None:
    """``exo bench --only serve``'s table and the HIL comparison."""
    from rich.table import Table

    t = Table(title=f"served controller over UDP loopback, {f['seconds']:g} s each ({f['cpu']})")
    for col in ("rate", "load", "round trip µs: median / p99 / p99.9 / max",
                "step µs: median / p99 / p99.9 / max", "deadline misses"):
        t.add_column(col)
    for r in f["runs"]:
        def q(d):
            return "—" if not d.get("n") else (f"{d['median']:.1f} / {d['p99']:.1f} / "
                                              f"{d['p99_9']:.1f} / {d['max']:.1f}")
        t.add_row(f"{r['rate_hz']:g} Hz", "one busy core" if r["load"] else "quiet",
                  q(r["rtt_us"]), q(r["controller_step_us"]),
                  f"{r['deadline_misses']} of {r['sent']}")
    console.print(t)
    quiet = [r for r in f["runs"] if r["rate_hz"] == 500.0 and not r["load"]]
    if quiet:
        r = quiet[0]
        ok = r["deadline_misses"] == 0 and r["rtt_us"].get("p99_9", float("inf")) <= 200.0
        console.print(f"goal (500 Hz, quiet): 0 misses and p99.9 round trip ≤ 200 µs: "
                      f"{r['deadline_misses']} misses, p99.9 {r['rtt_us'].get('p99_9', float('nan')):.0f} µs "
                      f"— {'met' if ok else 'MISSED'}", highlight=False)
    a, w = f["hil"]["against_simulate"], f["hil"]["wire"]
    console.print(f"HIL ({w['steps']} steps, {w['deadline_misses']} deadline misses) against exo "
                  f"simulate with delay_steps 1: {a['bit_equal_steps']}/{a['steps']} steps bit-equal "
                  f"in T_R, max |ΔT_R| {a['max_abs_diff_Nm']:.3g} N·m", highlight=False)


SERVE_COMMANDS = {"serve": serve, "hil": hil}
SERVE_EXAMPLES = {"serve": "exo serve --config configs/smoke.yaml --port 47000"}
"""``serve`` builds no artifact, so its example is here (``hil``'s is its stage's)."""
