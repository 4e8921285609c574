"""Everything the CLI prints: the consoles, messages, and the summaries as rich tables.

The tables the report also shows come from :mod:`exo.report.summaries` (one builder each), so
the terminal and the report cannot disagree; the ones only the terminal shows are built
here.
"""

from __future__ import annotations

import os
import sys

from rich.console import Console
from rich.markup import escape
from rich.table import Table

from exo.report import summaries

UNBOUNDED = 10_000
"""Columns of the output when it is not a terminal and ``COLUMNS`` is not set (a pipe, a
log, a CI transcript): wide enough that rich never cuts a cell with "…" nor wraps a line
(a table takes the width it needs, not this)."""

HELP_WIDTH = 120
"""Columns of ``-h`` output in a pipe without ``COLUMNS``: the help's boxes span the whole
width, so not :data:`UNBOUNDED`; enough for every option, metavar and default (a test
holds every command's help to no "…")."""


def output_width(stream=None, wide: int = UNBOUNDED) -> int | None:
    """The width to give rich for ``stream`` (default stdout): None (rich's own: the
    terminal's, or ``COLUMNS`` when set) on a terminal or with ``COLUMNS``, else ``wide``."""
    if os.environ.get("COLUMNS", "").strip().isdigit():
        return None
    stream = sys.stdout if stream is None else stream
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stream
        tty = False
    return None if tty else wide


console = Console(width=output_width(sys.stdout))
err_console = Console(stderr=True, width=output_width(sys.stderr))


def fmt(v: float, nd: int = 2) -> str:
    return f"{v:.{nd}f}"


def table(head: list[str], rows: list[list[str]], title: str | None = None,
          justify: str = "right") -> Table:
    """A rich table of a builder's ``(head, rows)``."""
    t = Table(title=title)
    for col in head:
        t.add_column(col, justify=justify)
    for row in rows:
        t.add_row(*row)
    return t


def warn(lines: list[str]) -> None:
    for line in lines:
        err_console.print(f"[yellow]warning:[/yellow] {escape(line)}", highlight=False, soft_wrap=True)


def error(line: str) -> None:
    err_console.print(f"[red]error:[/red] {escape(line)}", highlight=False, soft_wrap=True)


def say_replaced(manifest: dict) -> None:
    """One line when a stage rebuilt a cached artifact whose files were damaged."""
    damage = manifest.get("replaced_damaged_artifact")
    if damage and not manifest.get("cached"):
        warn([f"the cached artifact was damaged ({'; '.join(damage)}); rebuilt it"])


def print_outcome(folder, manifest: dict, show, why_cached: str = "", files: str = "") -> None:
    """What every stage command prints at its end: a rebuilt damaged artifact, whether the
    result was cached (``why_cached`` says on what), the stage's own table (``show()``),
    and where the artifact is (with ``files``, which of its files matter)."""
    say_replaced(manifest)
    if manifest.get("cached"):
        console.print(f"cached: {folder}{f' ({why_cached})' if why_cached else ''}")
    show()
    console.print(f"artifacts: {folder}{f' ({files})' if files else ''}")


def print_simulation(s: dict) -> None:
    if "case" in s:
        console.print(f"case: {summaries.case_line(s['case'])}")
    t = Table(title=f"{s['controller']} — {s['outcome']} ({s['steps']} steps)")
    t.add_column("joint")
    # short headers: the table fits an 80-column terminal
    cols = [("rms_tracking_error", "RMS error N·m"), ("rms_T_intd", "RMS T_intd"),
            ("relative_tracking_error", "relative"),
            ("human_rms_torque", "human N·m"), ("human_rms_torque_alone", "alone N·m"),
            ("human_torque_reduction_pct", "reduction %")]
    cols = [c for c in cols if c[0] in s]
    for _, title in cols:
        t.add_column(title, justify="right")
    for j, name in enumerate(s["joints"]):
        row = []
        for key, _ in cols:
            v = s[key][j]
            row.append(fmt(v, 1) if key == "human_torque_reduction_pct"
                       else fmt(v, 4) if key == "relative_tracking_error" else fmt(v))
        t.add_row(name, *row)
    console.print(t)
    if s.get("reason"):
        console.print(f"[red]diverged:[/red] {s['reason']}")
    if "within_bounds" in s:
        b = s["error_bounds"]
        over = "" if s["within_bounds"] or "relative_tracking_error" not in s else " (" + ", ".join(
            f"{j} {r:.3f} > {x:g}" for j, r, x in zip(s["joints"], s["relative_tracking_error"], b,
                                                    strict=True) if r > x) + ")"
        console.print(f"within the population's error bounds ({' / '.join(f'{x:.0%}' for x in b)} "
                      f"of RMS T_intd): {'yes' if s['within_bounds'] else 'no'}{over}",
                      highlight=False)
    if "reversing_moves_pct" in s:
        rev, hf = s["reversing_moves_pct"], s["power_above_5hz_pct"]
        console.print("T_R smoothness (ankle / knee / hip): moves reversing with |Δu| > 1 N·m "
                      + " / ".join(f"{x:.1f}" for x in rev) + " %, power above 5 Hz "
                      + " / ".join(f"{x:.1f}" for x in hf) + " %")
    if "rms_assistance_error" in s:  # in a world: against the true person's T_intd
        console.print("in this world T_intd is the controllers' Winter model at the sensed angles;"
                      " against the true person's, RMS(T_int − T_intd) is "
                      + " / ".join(f"{x:.2f}" for x in s["rms_assistance_error"]) + " N·m ("
                      + " / ".join(f"{100 * x:.1f}" for x in s["relative_assistance_error"])
                      + " % of its RMS)")
    if "solve_time_median_us" in s:
        console.print(f"NMPC solve ({s.get('kernels')}): median {s['solve_time_median_us']:.1f} µs, "
                      f"p95 {s['solve_time_p95_us']:.1f} µs, mean iterations "
                      f"{s['solver_iterations_mean']:.2f}, failures {s['solver_failures']}")


def print_nmpc_bench(r: dict) -> None:
    t = Table(title=f"NMPC per control step — {r['cpu']}")
    for col in ("solver", "median µs", "p95 µs", "samples"):
        t.add_column(col, justify="right")
    t.add_row(f"Gauss–Newton SQP ({r['kernels']})", fmt(r["gn_median_us"], 1),
              fmt(r["gn_p95_us"], 1), str(r["steps"]))
    t.add_row("IPOPT, cold-started, tol 1e-12", fmt(r["ipopt_median_us"], 1),
              fmt(r["ipopt_p95_us"], 1), str(r["ipopt_samples"]))
    if "ipopt_warm_median_us" in r:
        t.add_row(f"IPOPT, warm-started, tol {r['ipopt_warm_tol']:g}", fmt(r["ipopt_warm_median_us"], 1),
                  fmt(r["ipopt_warm_p95_us"], 1), str(r["ipopt_samples"]))
    t.add_row("disturbance observer update" + ("" if r["observer"] else " (off in this config)"),
              fmt(r["observer_update_median_us"], 2), fmt(r["observer_update_p95_us"], 2),
              str(r["steps"] - 1))
    console.print(t)
    diff = r["max_first_move_diff_Nm"]
    console.print(f"IPOPT / GN median ratio: {r['speedup_median']:.0f}×;  max |Δ first move| "
                  f"{'n/a in a world' if diff is None else f'{diff:.2e} N·m'};  GN mean iterations "
                  f"{r['gn_iterations_mean']:.2f}, failures {r['gn_failures']};  controller step "
                  f"median {r['controller_step_median_us']:.1f} µs;  whole loop "
                  f"{r['loop_step_median_us']:.1f} µs/step")
    if "ipopt_warm_median_us" in r:
        dw = r["ipopt_warm_max_first_move_diff_Nm"]
        console.print(f"warm-started IPOPT / GN median ratio: {r['speedup_warm_median']:.0f}× "
                      f"(tol {r['ipopt_warm_tol']:g}, the loosest whose first move agrees to "
                      f"1e-6 N·m: max |Δ| {'n/a in a world' if dw is None else f'{dw:.1e} N·m'})")
    p = r.get("profile")
    if p:
        console.print(f"GN profile: {p['per_iteration_us']:.1f} µs per iteration + "
                      f"{p['fixed_us']:.1f} µs fixed, {p['iterations_mean']:.2f} iterations mean; "
                      f"one residual + Jacobian evaluation ({p['residual_jacobian_ops']:,} "
                      f"operations) {p['residual_jacobian_us']:.1f} µs = "
                      f"{100 * p['residual_jacobian_share']:.0f} % of an iteration")


def print_world_bench(w: dict) -> None:
    lp = w["loop_us"]
    console.print(f"world ({', '.join(w['effects'])}), {w['steps']} steps × {w['repeats']}, "
                  f"medians:")
    console.print(f"  NMPC step: plain {w['nmpc_step_plain_us']:.1f} µs, predicting the lag and "
                  f"the delay {w['nmpc_step_aware_us']:.1f} µs ({w['aware_over_plain']:.2f}×)")
    pc = w["plant_calls"]
    console.print(f"  closed loop per step, sensors and actuator alone: PI {lp['ideal_pi']:.1f} → "
                  f"{lp['io_pi']:.1f} µs ({w['io_over_ideal_pi']:.2f}×), NMPC {lp['ideal_nmpc']:.1f} "
                  f"→ {lp['io_nmpc']:.1f} µs ({w['io_over_ideal_nmpc']:.2f}×)")
    console.print(f"  the whole world (its true plant takes {pc['plain']} plant calls a step, the "
                  f"ideal {pc['ideal']}): PI {lp['plain_pi']:.1f} µs ({w['world_over_ideal_pi']:.2f}×), "
                  f"NMPC {lp['plain_nmpc']:.1f} µs ({w['world_over_ideal_nmpc']:.2f}×)")


def print_gen_bench(g: dict) -> None:
    for label in ("one_worker", "all_workers"):
        r = g[label]
        console.print(f"gen-data: {r['samples']:,} samples in {r['runs']} rollouts, "
                      f"{r['workers']} worker{'s' if r['workers'] > 1 else ''}: "
                      f"{r['samples_per_s']:,.0f} samples/s ({r['generation_s']:.1f} s rollouts, "
                      f"{r['total_s']:.1f} s with writing)")
    console.print(f"gen-data scaling: {g['scaling']:.2f}× with {g['all_workers']['workers']} "
                  f"workers over one")


def print_speed_goals(rows: list[tuple[str, str, bool]], cpu: str) -> None:
    if not rows:
        return
    t = Table(title=f"speed goals, this run — {cpu}")
    for col in ("goal", "measured", "met"):
        t.add_column(col, justify="right")
    for goal, measured, met in rows:
        t.add_row(goal, measured, "yes" if met else "[bold red]no[/]")
    console.print(t)


def _engine_cell(per: dict, engine: str, field: str) -> str:
    """One controller's figure in one engine, "—" where it has no C twin."""
    return fmt(per[engine][field], 1) if engine in per else "—"


def print_loop_bench(b: dict) -> None:
    t = Table(title=f"closed loop, µs per control step: unseen case, {b['steps']} steps of "
                    f"{b['plant_calls']} plant calls, medians of {b['repeats']} — {b['cpu']}")
    engines = list(next(iter(b["controllers"].values())))
    tag = {"compiled": "C", "python": "Py"}
    cols = ["controller", *(f"{tag[g]} step" for g in engines), *(f"{tag[g]} loop" for g in engines),
            *(f"{tag[g]} loop−step" for g in engines)]
    if len(engines) > 1:
        cols.append("speed-up")
    for col in cols:
        t.add_column(col, justify="right")
    for name, per in b["controllers"].items():  # "—": no C twin (the Python loop alone)
        row = [name, *(_engine_cell(per, g, "step_us") for g in engines),
               *(_engine_cell(per, g, "loop_us") for g in engines),
               *(_engine_cell(per, g, "loop_without_controller_us") for g in engines)]
        if len(engines) > 1:
            row.append(f"{per['python']['loop_us'] / per['compiled']['loop_us']:.1f}×"
                       if "compiled" in per else "—")
        t.add_row(*row)
    console.print(t)
    console.print(f"C: the compiled loop (csrc/loop.c), Py: the Python loop (the reference); "
                  f"step: the controller's, loop−step: the loop's own cost (plant, sensing, "
                  f"recording). Human alone (plant only, Python loop): "
                  f"{b['human_alone_loop_us']:.1f} µs/step. Outcomes: "
                  f"{', '.join(f'{k} {v}' for k, v in b['outcomes'].items())}")


def print_train_bench(t: dict) -> None:
    console.print(f"train: {t['epoch_s_per_million']:.2f} s per full-batch epoch per million "
                  f"samples with dnn.kernel {t['kernel']} ({t['threads']} threads, "
                  f"{t['chunk_rows']}-row chunks)")
    if "gflops_fused" in t:
        ratio = t["epoch_s_per_million_torch"] / t["epoch_s_per_million_fused"]
        console.print(f"  torch {t['epoch_s_per_million_torch']:.2f} s ({t['gflops_torch']:.1f} "
                      f"GFLOP/s), fused {t['epoch_s_per_million_fused']:.2f} s "
                      f"({t['gflops_fused']:.1f} GFLOP/s): {ratio:.2f} x; the machine's float32 "
                      f"multiply-add peak {t['peak_gflops']:.0f} GFLOP/s on {t['threads']} "
                      f"threads (fused at {100 * t['gflops_fused'] / t['peak_gflops']:.0f} %)")
    console.print(f"inference, one sample: torch eager {t['torch_eager_us']:.1f} µs, numpy "
                  f"{t['numpy_us']:.1f} µs, hand-written C {t['compiled_c_us']:.2f} µs; whole "
                  f"hybrid controller step {t['hybrid_step_us']:.2f} µs")
    console.print(f"runtime guard, hybrid step with it: range "
                  f"{t['hybrid_guard_range_us']:.2f} µs, Mahalanobis "
                  f"{t['hybrid_guard_mahalanobis_us']:.2f} µs (the guard costs "
                  f"{t['hybrid_guard_range_us'] - t['hybrid_step_us']:.2f} / "
                  f"{t['hybrid_guard_mahalanobis_us'] - t['hybrid_step_us']:.2f} µs)")


def print_plan(specs) -> None:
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


def print_gen_data(m: dict) -> None:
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
    for step, sm in m.get("smoothness_by_step", {}).items():
        worst = " / ".join(f"{x:.1f}" for x in sm["worst_reversing_moves_pct"])
        colour = "red" if sm["runs_over_1pct"] else "green"
        console.print(f"  {step} ms: [{colour}]{sm['runs_over_1pct']} of {sm['runs']} runs"
                      f"[/{colour}] with > 1 % reversing moves (|Δu| > 1 N·m); worst "
                      f"{worst} % (ankle / knee / hip)")
    for run_id, reason in m.get("diverged", [])[:10]:
        console.print(f"  run {run_id} diverged: {reason}")


def print_training(m: dict) -> None:
    console.print(f"train MSE {m['final_train_mse_pct']:.4f} %, validation MSE "
                  f"{m['final_val_mse_pct']:.4f} % (outputs scaled to [-1, 1]; paper: 0.070 %)"
                  f" — {m['train_samples']:,} / {m['val_samples']:,} samples, "
                  f"{m['epochs']} epochs, {m['train_wall_s']:.0f} s")


def print_dagger(s: dict) -> None:
    rounds = summaries.with_round_zero_training(s["rounds"])
    console.print(table(*summaries.dagger_table(rounds),
                        title=f"DAgger ({s['controller']} drives, NMPC labels)"))


def note_recorded(cfg) -> None:
    """One line when the evaluation will run recorded squats (``evaluation.recorded``,
    perhaps inherited through ``extends:``): which, and how to leave them out."""
    rec = cfg.evaluation.recorded
    if rec:
        names = ", ".join(f"{os.path.basename(e.file)} ({e.body.mass:g} kg / {e.body.height:g} m)"
                          for e in rec)
        console.print(f"note: evaluation.recorded: {len(rec)} recorded squat"
                      f"{'s' * (len(rec) != 1)} evaluated too: {names}; "
                      "`--set evaluation.recorded=[]` (or `recorded: []` in the config) leaves "
                      "them out", highlight=False, soft_wrap=True, markup=False)


def print_evaluation(m: dict) -> None:
    if "controllers" in m:  # not with --only population
        console.print(table(*summaries.controllers_table(m), title="unseen case: " + ", ".join(
            f"{k}={v}" for k, v in m["case"].items())))
    if m.get("recorded"):
        console.print(table(*summaries.recorded_table(m), title="recorded squats"))
    if "compute_reduction_pct" in m:
        console.print(f"compute: hybrid {m['compute_ratio']:.0f}× faster than NMPC per step "
                      f"({m['compute_reduction_pct']:.2f} % less) on {m['cpu']}")
    if "population" in m:  # not with --only unseen
        console.print(table(*summaries.envelope_table(m["population"]),
                            title=summaries.population_caption(m["population"])))


def print_certificate(cert: dict) -> None:
    head, rows = summaries.certificate_table(cert)
    keep = [0, 1, 2, 4, 5]  # the terminal's: verdict, failures, bound, worst error (80 columns)
    console.print(table([head[i] for i in keep], [[r[i] for i in keep] for r in rows],
                        title=summaries.certificate_caption(cert)))
    for name, c in cert["controllers"].items():
        console.print(f"{name}: {c['claim']}", markup=False, highlight=False)
    failures = summaries.certificate_failures(cert)
    if failures:
        console.print("failures (each with the command that runs it again):")
        for line in failures:
            console.print(f"  {line}", soft_wrap=True, markup=False, highlight=False)


def print_goals(title: str, rows: list, expected: bool) -> None:
    """A goals table: a miss in red where the config is meant to meet it, else in yellow."""
    miss = "[red]NO[/red]" if expected else "[yellow]no[/yellow]"
    console.print(table(["goal", "measured", "met"],
                        [[goal, measured, "[green]yes[/green]" if ok else miss]
                         for goal, measured, ok in rows], title=title, justify="left"))


def print_report(table_json: dict) -> None:
    from exo.net.policy import was_warned  # the model's warnings, unless already said above

    warn([w for w in table_json.get("warnings", []) if not was_warned(w)])  # as its header says
    console.print(table(table_json["head"], table_json["rows"], title="paper vs this run"))
    expected = table_json.get("goals_expected", True)
    print_goals("goals", table_json["goals"], expected)
    if table_json.get("population_goals"):
        print_goals("population goals", table_json["population_goals"], expected)
    if not expected:
        console.print(f"(the '{table_json['config_name']}' config is a shrunken run: it is not "
                      "expected to meet the paper's goals; `make reproduce` runs the paper's)")


def print_export(m: dict, precision: str) -> None:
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


def print_crosscheck(f: dict) -> None:
    """``exo crosscheck``: per joint, MuJoCo against exo (crosscheck.json's figures)."""
    o, tol = f["one_step"], f["tolerances"]
    console.print(f"{f['engine']} {f['mujoco_version']}: {f['plant_calls']} × {f['substeps']} RK4 "
                  f"substeps of {f['substep_s']:.6g} s per {f['control_step_s']:g} s control step; "
                  f"model read back within {f['model']['max_difference']:.1e}", highlight=False)
    t = Table(title=f"one control step from {o['states']} recorded states (every {o['every']}): "
                    "max |MuJoCo − exo|")
    for col, just in (("figure", "left"), *((j, "right") for j in f["joints"]), ("bound", "right")):
        t.add_column(col, justify=just)
    rows = [("θ_h rad", "theta_h", tol["angle_rad"]), ("θ_R rad", "theta_r", tol["angle_rad"]),
            ("θ̇_h rad/s", "dtheta_h", None), ("θ̇_R rad/s", "dtheta_r", None),
            ("T_int N·m", "T_int", tol["T_int_Nm"]), ("felt T̂_int N·m", "T_felt", None)]
    for label, key, bound in rows:
        t.add_row(label, *(f"{v:.1e}" for v in o[key]), f"{bound:.0e}" if bound else "")
    d = f["dynamics"]
    for c in ("human", "robot"):
        t.add_row(f"G {c} N·m (at rest)", *(f"{v:.1e}" for v in d[f"G_{c}"]), "")
    console.print(t)
    cl = f.get("closed_loop")
    if cl:
        t = Table(title=f"closed loop, {f['controller']} ({cl['steps']} steps); relative error: "
                        "RMS(T_int − T_intd) / RMS T_intd")
        t.add_column("figure", justify="left")
        for j in f["joints"]:
            t.add_column(j, justify="right")
        for label, key, nd in (("relative error", "relative_tracking_error", 4),
                               ("torque reduction %", "human_torque_reduction_pct", 2)):
            ex, mj, df = cl["exo"][key], cl["mujoco"][key], cl["difference"][key]
            t.add_row(f"{label}, exo / MuJoCo",
                      *(f"{a:.{nd}f} / {b:.{nd}f}" for a, b in zip(ex, mj, strict=True)))
            t.add_row(f"{label}, Δ", *(f"{c:.1e}" for c in df))
        s = cl["series_max_difference"]
        t.add_row("max |Δθ_R| rad over the run", *(f"{v:.1e}" for v in s["theta_r"]))
        t.add_row("max |ΔT_int| N·m over the run", *(f"{v:.1e}" for v in s["T_int"]))
        if "rounding_floor" in cl:
            fl = cl["rounding_floor"]
            t.add_row(f"  exo itself, θ_R(0) + {fl['probe_rad']:.0e} rad",
                      *(f"{v:.1e}" for v in fl["series_max_difference"]["T_int"]))
        console.print(t)
        if cl.get("within_rounding_floor") is False:
            console.print("[yellow]the closed loops differ by more than 10 × exo's own rounding "
                          "floor[/yellow]")
    ok = f["within_tolerance"]
    console.print(f"within tolerance: {'yes' if ok else '[red]NO[/red]'}")


def print_calibration(p: dict) -> None:
    """``exo calibrate``'s table: the base parameters, table / identified / true."""
    t = Table(title=f"person {p['body']['mass']:g} kg / {p['body']['height']:g} m: gravity's "
                    "base parameters, kg·m")
    for col in ("parameter", "table", "identified ± SE", "true (simulated)", "error %"):
        t.add_column(col, justify="right" if col != "parameter" else "left")
    truth = p["truth"]
    for i, name in enumerate(p["base_names"]):
        t.add_row(name, f"{p['table_base_params'][i]:.3f}",
                  f"{p['base_params'][i]:.3f} ± {p['base_se'][i]:.3f}",
                  f"{truth['base_params'][i]:.3f}", f"{truth['error_pct'][i]:+.2f}")
    console.print(t)

    def trio(v, fmt=".2f") -> str:
        return " / ".join(format(x, fmt) for x in v)

    console.print(f"sensor bias {trio(p['sensor_bias'])} N·m, cuff gains (ankle = 1) "
                  f"{trio(p['sensor_gain'], '.3f')}, strap stiffness {trio(p['strap_stiffness'], '.0f')} "
                  f"N·m/rad (nominal {trio(p['strap_stiffness_nominal'], '.0f')})")
    if p["passive_stiffness"] is not None:
        console.print(f"passive stiffness {trio(p['passive_stiffness'], '.1f')} N·m/rad; residual σ "
                      f"{trio(p['residual_sigma'])} N·m (ankle / knee / hip)")
    console.print(f"{len(p['poses_deg'])} poses (condition number {p['condition_number']:.0f}), "
                  f"{len(p['dropped'])} dropped; manoeuvre {p['manoeuvre_s']:.0f} s, fit "
                  f"{p['compute_s']:.2f} s")
    for d in p["dropped"]:
        console.print(f"  dropped pose {d['pose']}: {d['reason']}")
