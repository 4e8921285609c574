"""One builder per summary table, shared by the terminal and the report, so the two
cannot disagree.

Each builder is a pure function of the artifacts' JSON (``metrics.json`` of ``exo
evaluate``, ``summary.json`` of ``exo dagger``, a train manifest) returning ``(head,
rows)``: the column titles and the rows, every cell already formatted as text.  The CLI
renders them with rich, the report as Markdown and HTML.
"""

from __future__ import annotations

import json
from pathlib import Path

from exo.config.names import CONTROLLER_LABELS as LABELS
from exo.report.paper import PAPER

Table = tuple[list[str], list[list[str]]]
"""Column titles and rows of text."""


def joints(values, fmt: str = ".2f", scale: float = 1.0) -> str:
    """'a / k / h' of a per-joint sequence."""
    return " / ".join(format(scale * x, fmt) for x in values)


def _triple(m: dict, key: str, fmt: str) -> str:
    """'a / k / h' of a run's per-joint metric; '—' for a diverged run, whose numbers only
    measure the blow-up."""
    if m.get("outcome") != "ok" or key not in m:
        return "—"
    return joints(m[key], fmt)


def case_line(c: dict) -> str:
    """The case of a ``summary.json``, in one line (printed and the figure's title)."""
    dist = (f"disturbance ×{c['disturbance_scale']:g}"
            + (f" phase {c['disturbance_phase']:.3g} rad" if c["disturbance_phase"] else "")
            if c["disturbance"] else "no disturbance")
    off = (", offset " + "/".join(f"{v:g}" for v in c["initial_offset_deg"]) + " deg"
           if any(c["initial_offset_deg"]) else "")
    robot = (", robot " + "/".join(f"{m:g}" for m in c["robot_masses"]) + " kg"
             if c.get("robot_masses") else "")
    squat = (f"recorded {c['reference']} ({c['duration']:.2f} s)" if c.get("reference") else
             f"{c['cycle_time']:g} s cycle × {c['n_cycles']}, trajectory {c['trajectory']}")
    return (f"{c['mass']:g} kg / {c['height']:g} m, {squat}, control step "
            f"{c['control_step'] * 1e3:g} ms, {dist}{off}{robot}"
            + (f", world draw '{c['world_tag']}'" if c.get("world_tag") else ""))


def paper_table(metrics: dict, train_manifest: dict) -> Table:
    """The paper's numbers beside this run's."""
    c = metrics["controllers"]
    h, n = c["hybrid"], c["nmpc"]
    red = h.get("human_torque_reduction_pct", [float("nan")] * 3)
    rows = [
        ["training MSE (%)", f"{PAPER['train_mse_pct']:.3f}", f"{train_manifest['final_train_mse_pct']:.4f} "
                                       f"(val {train_manifest['final_val_mse_pct']:.4f})"],
        ["RMS human torque reduction ankle / knee / hip (%)",
         " / ".join(f"{x:g}" for x in PAPER["reduction_pct"]),
         " / ".join(f"{x:.1f}" for x in red)],
        ["NMPC per control step (ms)", f"{PAPER['nmpc_ms']:g}",
         f"{n.get('step_time_median_us', float('nan')) / 1e3:.4f}"],
        ["hybrid per control step (ms)", f"{PAPER['hybrid_ms']:g}",
         f"{h.get('step_time_median_us', float('nan')) / 1e3:.4f}"],
        ["compute reduction hybrid vs NMPC (%)", f"{PAPER['compute_reduction_pct']:g}",
         f"{metrics.get('compute_reduction_pct', float('nan')):.2f}"],
    ]
    if "nmpc_ipopt" in metrics:
        ip = metrics["nmpc_ipopt"]
        rows.insert(3, ["NMPC per control step, IPOPT cold-started at tol 1e-12 (ms)",
                        f"{PAPER['nmpc_ms']:g} (SNOPT)",
                        f"{ip['step_time_median_us'] / 1e3:.3f}"])
        rows.append(["compute reduction hybrid vs IPOPT-NMPC, cold-started at tol 1e-12 (%)",
                     f"{PAPER['compute_reduction_pct']:g}",
                     f"{metrics['compute_reduction_vs_ipopt_pct']:.3f}"])
    if "nmpc_ipopt_warm" in metrics:
        ip = metrics["nmpc_ipopt_warm"]
        rows.insert(4, [f"NMPC per control step, IPOPT warm-started at tol {ip['tol']:g} (ms)",
                        f"{PAPER['nmpc_ms']:g} (SNOPT)",
                        f"{ip['step_time_median_us'] / 1e3:.3f}"])
        rows.append(["compute reduction hybrid vs warm-started IPOPT-NMPC (%)",
                     f"{PAPER['compute_reduction_pct']:g}",
                     f"{metrics['compute_reduction_vs_ipopt_warm_pct']:.3f}"])
    return ["quantity", "paper", "this run"], rows


def controllers_table(metrics: dict) -> Table:
    """The unseen case, one row per controller (the human alone left out)."""
    rows = []
    for name in [k for k in LABELS if k in metrics["controllers"] and k != "none"]:
        m = metrics["controllers"][name]
        rows.append([LABELS[name], m["outcome"] if m["outcome"] == "ok" else f"diverged: {m['reason']}",
                     _triple(m, "rms_tracking_error", ".2f"),
                     _triple(m, "human_torque_reduction_pct", ".1f"),
                     _triple(m, "reversing_moves_pct", ".1f"),
                     _triple(m, "power_above_5hz_pct", ".1f"),
                     f"{m.get('step_time_median_us', float('nan')):.2f}",
                     f"{m.get('step_time_p95_us', float('nan')):.2f}"])
    return ["controller", "outcome", "RMS(T_int−T_intd) N·m a/k/h",
            "human torque reduction % a/k/h", "reversing moves % a/k/h",
            "T_R power above 5 Hz % a/k/h", "step µs median", "step µs p95"], rows


def recorded_table(metrics: dict) -> Table:
    """The recorded squats (``evaluation.recorded``), one row per squat and controller."""
    rows = []
    for r in metrics.get("recorded", []):
        where = f"{Path(r['file']).name}" + (f":{r['cycle']}" if r.get("cycle") else "")
        for name in [k for k in LABELS if k in r["controllers"] and k != "none"]:
            m = r["controllers"][name]
            rows.append([where, f"{r['mass']:g} kg / {r['height']:g} m", f"{r['duration']:.2f}",
                         LABELS[name],
                         m["outcome"] if m["outcome"] == "ok" else f"diverged: {m['reason']}",
                         _triple(m, "rms_tracking_error", ".2f"),
                         _triple(m, "relative_tracking_error", ".3f"),
                         _triple(m, "human_torque_reduction_pct", ".1f")])
    return ["recorded squat", "body", "s", "controller", "outcome",
            "RMS(T_int−T_intd) N·m a/k/h", "relative a/k/h", "human torque reduction % a/k/h"], rows


def envelope_share_table(metrics: dict, pop: dict | None) -> Table | None:
    """How much of each run a learned controller's network knew: the share of steps whose
    input lies outside its training envelope by the guard's test (``guard``), on the
    unseen case, each recorded squat and the population (median and worst cell, cells with
    any step outside); None when no run reports it."""
    rows = []

    def add(where: str, controllers: dict) -> None:
        for name in [k for k in LABELS if k in controllers]:
            m = controllers[name]
            if "outside_envelope_pct" in m:
                rows.append([where, LABELS[name], f"{m['outside_envelope_pct']:.1f}", "", ""])

    add("unseen case", metrics.get("controllers", {}))
    for r in metrics.get("recorded", []):
        add(f"{Path(r['file']).name}" + (f":{r['cycle']}" if r.get("cycle") else ""),
            r["controllers"])
    for name, e in ((pop or {}).get("envelope") or {}).items():
        if "median_outside_envelope_pct" in e:
            rows.append(["population", LABELS[name], f"{e['median_outside_envelope_pct']:.1f}",
                         f"{e['max_outside_envelope_pct']:.1f}",
                         f"{e['cells_outside_envelope']}/{e['cells']}"])
    if not rows:
        return None
    return ["runs", "controller", "steps outside the envelope % (population: median cell)",
            "worst cell %", "cells with a step outside"], rows


def margins_table(m: dict) -> Table:
    """The robustness margins (exo.evaluate.margins), one row per controller: each sweep's cells
    within bounds from easy to hard, and its margin."""
    sweeps = m["sweeps"]
    head = ["controller"]
    for kind, sw in sweeps.items():
        head += [f"{kind} {v:g}" for v in sw["values"]] + [f"{kind} margin, {sw['unit']}"]
    rows = []
    for name in m["controllers"]:
        row = [LABELS[name]]
        for sw in sweeps.values():
            best = sw["margin"][name]
            row += [str(c) for c in sw["within_bounds_cells"][name]]
            row.append("—" if best is None else f"{best:g}")
        rows.append(row)
    return head, rows


def population_caption(pop: dict) -> str:
    """The population's size and error bounds in one line."""
    b = pop["error_bounds"]
    return (f"population: {len(pop['cells'])} cells, {pop['tasks']} tasks; bounds "
            f"{b[0]:.0%} / {b[1]:.0%} / {b[2]:.0%} of RMS T_intd (a/k/h)")


def envelope_table(pop: dict) -> Table:
    """The population's robustness envelope, one row per controller."""
    rows = []
    for name, e in pop["envelope"].items():
        med, mx = e["median_worst_relative_error"], e["max_worst_relative_error"]
        rows.append([LABELS[name], f"{e['stable_cells']}/{e['cells']} "
                                   f"({100 * e['stable_cells'] / e['cells']:.0f} %)",
                     f"{e['within_bounds_cells']}/{e['cells']} "
                     f"({100 * e['within_bounds_cells'] / e['cells']:.0f} %)",
                     f"{e['diverged_runs']}/{e['runs']}",
                     joints(med, ".1f", 100) if med else "—",
                     joints(mx, ".1f", 100) if mx else "—",
                     _worst_share(e, "max_worst_reversing_moves_pct"),
                     _worst_share(e, "max_worst_power_above_5hz_pct")])
    return ["controller", "stable cells", "cells within bounds", "diverged runs",
            "median over stable cells of the worst error % a/k/h",
            "max over stable cells % a/k/h", "worst reversing moves % a/k/h",
            "worst T_R power above 5 Hz % a/k/h"], rows


def _worst_share(envelope: dict, key: str) -> str:
    v = envelope.get(key)
    return joints(v, ".1f") if v else "—"


def with_round_zero_training(rounds: list[dict]) -> list[dict]:
    """The DAgger rounds, round 0 (exo train's model, whose numbers ``summary.json`` does
    not repeat) completed from its model's ``manifest.json`` where that is readable.  The one
    function here that reads a file."""
    out = []
    for r in rounds:
        if "final_train_mse_pct" not in r and Path(r["model"], "manifest.json").is_file():
            r = {**json.loads(Path(r["model"], "manifest.json").read_text()), **r}
        out.append(r)
    return out


def dagger_table(rounds: list[dict], per_round: list[dict] | None = None) -> Table:
    """One row per DAgger round: samples added, training MSE, the learned controllers'
    stable / within-bounds population cells; with ``per_round`` (the population goals
    measured per round, :func:`exo.report.goals.round_goals`) also the hybrid's worst ratio to
    NMPC + PI."""
    rows = []
    for k, r in enumerate(rounds):
        env = r.get("envelope", {})

        def cells(name, env=env):
            e = env.get(name)
            return f"{e['stable_cells']} / {e['within_bounds_cells']} of {e['cells']}" if e else "—"

        row = [str(r["round"]), f"{r['samples']:,}" if "samples" in r else "—",
               (f"{r['final_train_mse_pct']:.4f} / {r['final_val_mse_pct']:.4f}"
                if "final_train_mse_pct" in r else "—"),
               cells("hybrid"), cells("nmpc-dnn")]
        if per_round is not None:
            g = per_round[k]
            worst = g.get("hybrid_over_nmpc_pi_worst")
            row.append(f"{joints(worst)} ({g['hybrid_over_nmpc_pi_cells_above_1_5']} cells > 1.5)"
                       if worst else "—")
        rows.append(row)
    head = ["round", "samples added", "train / val MSE %", "hybrid stable / in bounds",
            "NMPC-DNN stable / in bounds"]
    if per_round is not None:
        head.append("hybrid ÷ NMPC + PI, worst cell a / k / h")
    return head, rows


def world_table(metrics: dict) -> Table:
    """In a world: the population envelope per controller in the ideal world and in this
    one side by side, and the assistance error the controllers' human model costs
    (RMS(T_int − the true person's T_intd) over its RMS, median over stable cells)."""
    real, ideal = metrics["population"]["envelope"], metrics["world"].get("ideal", {}).get(
        "envelope", {})
    rows = []
    for name, e in real.items():
        i = ideal.get(name)

        def cells(env):
            return (f"{env['stable_cells']} / {env['within_bounds_cells']} of {env['cells']}"
                    if env else "—")

        def med(env):
            v = env.get("median_worst_relative_error") if env else None
            return joints(v, ".1f", 100) if v else "—"

        a = e.get("median_assistance_error")
        rows.append([LABELS[name], cells(i), med(i), cells(e), med(e),
                     joints(a, ".1f", 100) if a else "—"])
    return ["controller", "ideal world: stable / within bounds", "ideal: median worst error %",
            "this world: stable / within bounds", "this world: median worst error %",
            "assistance error % (true person), median"], rows


def sensitivity_table(metrics: dict) -> Table:
    """Each effect of the world alone on the study's cells: cells within bounds per
    controller (of the cells), and the worst error of the stable ones."""
    sens = metrics["world"]["sensitivity"]
    names = list(next(iter(sens["rows"].values())))
    rows = []
    for label, per in sens["rows"].items():
        row = [label]
        for name in names:
            e = per[name]
            worst = e.get("max_worst_relative_error")
            row.append(f"{e['within_bounds_cells']}/{e['cells']}"
                       + (f" (worst {joints(worst, '.0f', 100)})" if worst else ""))
        rows.append(row)
    return ["effect (alone)", *(f"{LABELS[n]}: within bounds (worst % a/k/h)" for n in names)], rows


def certificate_caption(cert: dict) -> str:
    """What a certificate is about, in one line."""
    d, dist = cert["design"], cert["distribution"]
    design = (f"fixed N = {d['looks'][0]}" if d["kind"] == "fixed"
              else f"sequential, {len(d['looks'])} looks up to {d['looks'][-1]} runs")
    return (f"certificate: P(within bounds) ≥ {1 - d['epsilon']:.4g} at confidence "
            f"{100 * d['confidence']:.4g} % ({design}; seed {cert['seed']}, {cert['runs']} runs, "
            f"bounds {joints(dist['error_bounds'], 'g')})")


def certificate_table(cert: dict) -> Table:
    """Per certified controller: the verdict, failures, the Clopper–Pearson bound, the
    worst and mean relative error and the torque reduction over the stable runs."""
    head = ["controller", "verdict", "failed / runs", "diverged", "P(within) ≥",
            "worst rel. error a / k / h", "mean rel. error a / k / h", "torque reduction %"]
    rows = []
    for name, c in cert["controllers"].items():
        rows.append([
            LABELS.get(name, name), c["state"], f"{c['failures']} / {c['runs']}",
            str(c["diverged"]), f"{c['lower_bound']:.4f}",
            joints(c["worst_relative_error"], ".3f") if c["worst_relative_error"] else "—",
            joints(c["mean_relative_error"], ".3f") if c["mean_relative_error"] else "—",
            (joints(c["mean_human_torque_reduction_pct"], ".1f")
             if c["mean_human_torque_reduction_pct"] else "—")])
    return head, rows


def certificate_failures(cert: dict, limit: int = 10) -> list[str]:
    """The first ``limit`` failures of each controller: the case, why, and the command
    that runs it again."""
    out = []
    for name, c in cert["controllers"].items():
        for f in c["failure_list"][:limit]:
            case = f["case"]
            out.append(f"{LABELS.get(name, name)}, run {f['index']} "
                       f"({case['body']['mass']:.1f} kg / {case['body']['height']:.2f} m, "
                       f"T = {case['cycle_time']:.2f} s, trajectory {case['trajectory']}): "
                       f"{f['reason']} — {f['command']}")
        more = c["failures"] - min(limit, len(c["failure_list"]))
        if more > 0:
            out.append(f"{LABELS.get(name, name)}: {more} more failures in runs.json")
    return out
