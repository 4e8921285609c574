"""``exo report``: the paper's figures and numbers, recomputed from artifacts only.

Reads ``train/<key>/history.json`` and ``evaluate/<key>/{results.h5, metrics.json}``
(never simulates) and writes ``<artifacts>/report/<key>/``::

    report.md, report.html    the table "paper vs this run", the goals, the population
                              envelope and its diverged runs by name
    fig4_training_mse.png     train / validation MSE per epoch
    fig5_tracking.png         T_int vs T_intd per joint: hybrid, NMPC-DNN, NMPC
    fig6_hybrid_split.png     hybrid T_R and its DNN and PI parts
    fig7_robot_states.png     robot angles and velocities under the hybrid
    fig8_human_torque.png     human joint torque with the hybrid robot and alone
    population_cycle_time.png  robustness map per controller, bodies × cycle time
    population_disturbance.png robustness map per controller, bodies × disturbance scale
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from exo import __version__
from exo.artifacts import check_cached, ensure_writable, publish, stage_dir
from exo.config import content_hash
from exo.h5io import read_group
from exo.model import JOINTS

PAPER = {"train_mse_pct": 0.070, "reduction_pct": (30.9, 41.8, 29.7), "nmpc_ms": 60.0,
         "hybrid_ms": 0.04, "compute_reduction_pct": 99.93}
"""The paper's numbers (Section 4), the one place they are typed."""
GOALS = {"hybrid_vs_dnn": 0.3, "hybrid_vs_nmpc": 1.0, "hybrid_step_us": 5.0}
"""The goals' thresholds: hybrid error ≤ this × NMPC-DNN's and × NMPC's, step time (µs)."""
LABELS = {"nmpc": "NMPC", "nmpc+pi": "NMPC + PI", "pi": "PI alone", "nmpc-dnn": "NMPC-DNN",
          "hybrid": "Hybrid NMPC-DNN-PI", "none": "human alone"}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


DPI = 150


def _change(pct: float) -> str:
    """An RMS change in words, so its sign cannot be misread."""
    return f"RMS reduced by {pct:.1f} %" if pct >= 0 else f"RMS increased by {-pct:.1f} %"


def case_title(case: dict) -> str:
    return (f"{case['mass']:g} kg / {case['height']:g} m, {case['cycle_time']:g} s cycle × "
            f"{case['n_cycles']}, trajectory {case['trajectory']}, disturbance "
            f"{'on' if case['disturbance'] else 'off'}")


def fig_training(history: list[dict], path: Path) -> None:
    from matplotlib.ticker import MaxNLocator

    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ep = [h["epoch"] for h in history]
    ax.semilogy(ep, [h["train_mse_pct"] for h in history], label="train")
    ax.semilogy(ep, [h["val_mse_pct"] for h in history], label="validation (held-out runs)")
    ax.axhline(PAPER["train_mse_pct"], color="k", ls="--", lw=1,
               label=f"paper: {PAPER['train_mse_pct']:.3f} %")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("epoch")
    ax.set_ylabel("MSE (%) on outputs scaled to [−1, 1]")
    ax.set_title("Fig. 4 — training MSE per epoch")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _per_joint(path: Path, title, draw, suptitle: str, ylabel: str = "N·m") -> None:
    """One panel per joint: ``draw(ax, j)`` plots, ``title(j, name)`` names the panel; one
    legend for the figure, below the panels."""
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.4))
    for j, name in enumerate(JOINTS):
        draw(ax[j], j)
        ax[j].set_title(title(j, name), fontsize=10)
        ax[j].set_xlabel("t (s)")
        ax[j].set_ylabel(ylabel)
    handles, labels = ax[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    fig.suptitle(suptitle, fontsize=11)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def fig_tracking(runs: dict[str, dict], path: Path, case: str) -> None:
    def draw(ax, j):
        ref = runs["hybrid"]
        ax.plot(ref["t"], ref["T_intd"][:, j], "k--", lw=1.4, label="desired $T_{int,d}$ (hybrid run)")
        for key, style in (("hybrid", "-"), ("nmpc-dnn", "-"), ("nmpc", ":")):
            if key in runs:
                ax.plot(runs[key]["t"], runs[key]["T_int"][:, j], style, lw=1,
                        label=f"$T_{{int}}$, {LABELS[key]}")

    _per_joint(path, lambda j, name: f"{name}: interaction torque", draw,
               f"Fig. 5 — interaction torque against its desired value; {case}")


def fig_split(r: dict, path: Path, case: str) -> None:
    def draw(ax, j):
        ax.plot(r["t"], r["T_R"][:, j], "k", lw=1.4, label="robot torque $T_R$ (sum)")
        ax.plot(r["t"], r["O"][:, j], lw=1, label="network output O")
        ax.plot(r["t"], r["P"][:, j], lw=1, label="proportional part $K_P\\,ΔF$")
        ax.plot(r["t"], r["I"][:, j], lw=1, label="integral part $K_I\\,ΣΔF$")

    _per_joint(path, lambda j, name: f"{name}: hybrid torque and its parts", draw,
               f"Fig. 6 — Hybrid NMPC-DNN-PI torque split; {case}")


def fig_states(r: dict, path: Path, case: str) -> None:
    def draw(ax, j):
        ax.plot(r["t"], np.degrees(r["theta_ref"][:, j]), "k--", lw=1.2, label="reference")
        ax.plot(r["t"], np.degrees(r["theta_h"][:, j]), lw=1.2, label="human")
        ax.plot(r["t"], np.degrees(r["theta_r"][:, j]), lw=1, label="robot")

    _per_joint(path, lambda j, name: f"{name} angle", draw,
               f"Fig. 7 — joint angles under the hybrid; {case}", ylabel="deg")


def fig_human(r: dict, alone: dict, red: list[float], path: Path, case: str) -> None:
    def draw(ax, j):
        ax.plot(alone["t"], alone["T_H"][:, j], lw=1.2, label="human alone (no robot)")
        ax.plot(r["t"], r["T_H"][:, j], lw=1.2, label="with the hybrid-controlled robot")

    _per_joint(path, lambda j, name: f"{name}: {_change(red[j])}", draw,
               f"Fig. 8 — human joint torque; {case}")


def _map_grid(pop: dict, name: str, which: str):
    """Bodies (rows) × condition (columns) of one map for one controller: the worst joint's
    error as a multiple of its bound (NaN where a run diverged) and the diverged mask."""
    cells = [c for c in pop["cells"] if which in c["maps"]]
    key = "cycle_time" if which == "cycle" else "disturbance_scale"
    bodies = sorted({(c["height"], c["bmi"]) for c in cells})
    conds = sorted({c[key] for c in cells})
    grid = np.full((len(bodies), len(conds)), np.nan)
    diverged = np.zeros_like(grid, dtype=bool)
    bounds = np.asarray(pop["error_bounds"])
    for c in cells:
        i, k = bodies.index((c["height"], c["bmi"])), conds.index(c[key])
        m = c["controllers"][name]
        if m["diverged"]:
            diverged[i, k] = True
        elif m["worst_relative_error"] is not None:
            grid[i, k] = float(np.max(np.asarray(m["worst_relative_error"]) / bounds))
    return bodies, conds, grid, diverged


def fig_population(pop: dict, which: str, path: Path) -> None:
    """One robustness map per controller; colour: the worst joint's RMS(T_int − T_intd) /
    RMS(T_intd) over the cell's trajectories, as a multiple of that joint's bound."""
    from matplotlib.colors import LogNorm

    plt = _plt()
    names = pop["controllers"]
    first = _map_grid(pop, names[0], which)
    bodies, conds = first[0], first[1]
    fig, axes = plt.subplots(1, len(names), figsize=(2.2 * len(names) + 2.5, 0.32 * len(bodies) + 2.2),
                             sharey=True, squeeze=False)
    norm = LogNorm(vmin=0.1, vmax=10)
    im = None
    for ax, name in zip(axes[0], names, strict=True):
        _, _, grid, div = _map_grid(pop, name, which)
        im = ax.imshow(np.clip(grid, 0.1, 10), cmap="RdYlGn_r", norm=norm, aspect="auto")
        for i in range(len(bodies)):
            for k in range(len(conds)):
                if div[i, k]:
                    ax.add_patch(plt.Rectangle((k - 0.5, i - 0.5), 1, 1, color="k"))
                    ax.text(k, i, "diverged", ha="center", va="center", color="w", fontsize=6)
                elif np.isfinite(grid[i, k]):
                    ax.text(k, i, f"{grid[i, k]:.2g}", ha="center", va="center", fontsize=6)
        ax.set_xticks(range(len(conds)), [f"{c:g}" for c in conds], fontsize=7)
        ax.set_xlabel("cycle time (s)" if which == "cycle" else "disturbance scale")
        ax.set_title(LABELS[name], fontsize=9)
    axes[0][0].set_yticks(range(len(bodies)),
                          [f"{h:.2f} m, BMI {b:g} ({b * h * h:.0f} kg)" for h, b in bodies],
                          fontsize=7)
    fig.colorbar(im, ax=axes[0].tolist(), label="worst-joint error / its bound (≤ 1: within)")
    fig.suptitle("Robustness map — bodies × " + ("cycle time" if which == "cycle" else
                                                "disturbance scale"), fontsize=10)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)


def envelope_rows(pop: dict) -> list[list[str]]:
    rows = []
    for name, e in pop["envelope"].items():
        med, mx = e["median_worst_relative_error"], e["max_worst_relative_error"]
        rows.append([LABELS[name], f"{e['stable_cells']}/{e['cells']} "
                                   f"({100 * e['stable_cells'] / e['cells']:.0f} %)",
                     f"{e['within_bounds_cells']}/{e['cells']} "
                     f"({100 * e['within_bounds_cells'] / e['cells']:.0f} %)",
                     f"{e['diverged_runs']}/{e['runs']}",
                     " / ".join(f"{100 * x:.1f}" for x in med) if med else "—",
                     " / ".join(f"{100 * x:.1f}" for x in mx) if mx else "—"])
    return rows


ENVELOPE_HEAD = ["controller", "stable cells", "cells within bounds", "diverged runs",
                 "median over stable cells of the worst error % a/k/h",
                 "max over stable cells % a/k/h"]


def _triple(m: dict, key: str, scale: float, fmt: str) -> str:
    """'a / k / h' of a per-joint metric; '—' for a diverged run, whose numbers only
    measure the blow-up."""
    if m.get("outcome") != "ok" or key not in m:
        return "—"
    return " / ".join(format(scale * x, fmt) for x in m[key])


def goals(metrics: dict, train_manifest: dict) -> list[tuple[str, str, bool]]:
    """The issue's goals, each as (goal, measured, met)."""
    c = metrics["controllers"]
    out = []
    mse = train_manifest["final_train_mse_pct"]
    val = train_manifest["final_val_mse_pct"]
    out.append((f"train MSE ≤ {PAPER['train_mse_pct']:.3f} %",
                f"{mse:.4f} % (validation {val:.4f} %)", mse <= PAPER["train_mse_pct"]))
    h, d, n = c["hybrid"], c["nmpc-dnn"], c["nmpc"]
    if all("rms_tracking_error" in x for x in (h, d, n)):
        ratio = np.asarray(h["rms_tracking_error"]) / np.asarray(d["rms_tracking_error"])
        lim = GOALS["hybrid_vs_dnn"]
        out.append((f"hybrid RMS tracking error ≤ {lim:g} × NMPC-DNN's, every joint",
                    " / ".join(f"{x:.3f}" for x in ratio), bool(np.all(ratio <= lim))))
        vs = np.asarray(h["rms_tracking_error"]) / np.asarray(n["rms_tracking_error"])
        out.append(("hybrid RMS tracking error no worse than NMPC's, every joint",
                    "hybrid/NMPC " + " / ".join(f"{x:.2f}" for x in vs),
                    bool(np.all(vs <= GOALS["hybrid_vs_nmpc"]))))
    if "human_torque_reduction_pct" in h:
        red = np.asarray(h["human_torque_reduction_pct"])
        paper = " / ".join(f"{x:g}" for x in PAPER["reduction_pct"])
        out.append((f"human RMS torque reduction ≥ paper's ({paper} %)",
                    " / ".join(f"{x:.1f}" for x in red), bool(np.all(red >= PAPER["reduction_pct"]))))
    env = metrics.get("population", {}).get("envelope", {})
    if "nmpc" in env:
        e = env["nmpc"]
        out.append(("NMPC (the expert) stable on every population cell",
                    f"{e['stable_cells']}/{e['cells']}", e["stable_cells"] == e["cells"]))
        out.append(("NMPC within the error bounds on every population cell",
                    f"{e['within_bounds_cells']}/{e['cells']}",
                    e["within_bounds_cells"] == e["cells"]))
    if "step_time_median_us" in h:
        lim = GOALS["hybrid_step_us"]
        out.append((f"hybrid controller step ≤ {lim:g} µs median",
                    f"{h['step_time_median_us']:.2f} µs", h["step_time_median_us"] <= lim))
    return out


def _data_uri(path: Path) -> str:
    import base64

    return "data:image/png;base64," + base64.b64encode(path.read_bytes()).decode()


def _render(blocks: list[tuple], title: str, folder: Path) -> tuple[str, str]:
    """Markdown (figures as files beside it) and a self-contained HTML page (figures
    embedded), so report.html can be mailed or attached on its own."""
    md, ht = [f"# {title}", ""], [f"<html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
                                  "<style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
                                  "td,th{border:1px solid #ccc;padding:4px 8px}"
                                  "table{border-collapse:collapse}"
                                  "</style></head><body>", f"<h1>{html.escape(title)}</h1>"]
    for kind, *rest in blocks:
        if kind == "h2":
            md += [f"## {rest[0]}", ""]
            ht.append(f"<h2>{html.escape(rest[0])}</h2>")
        elif kind == "p":
            md += [rest[0], ""]
            ht.append(f"<p>{html.escape(rest[0])}</p>")
        elif kind == "table":
            head, rows = rest
            md.append("| " + " | ".join(head) + " |")
            md.append("|" + "---|" * len(head))
            md += ["| " + " | ".join(r) + " |" for r in rows]
            md.append("")
            ht.append("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>")
            ht += ["<tr>" + "".join(f"<td>{html.escape(x)}</td>" for x in r) + "</tr>" for r in rows]
            ht.append("</table>")
        elif kind == "img":
            md += [f"![{rest[1]}]({rest[0]})", ""]
            ht.append(f"<p><img src='{_data_uri(folder / rest[0])}' alt='{html.escape(rest[1])}' "
                      "style='max-width:100%'></p>")
    ht.append("</body></html>")
    return "\n".join(md), "\n".join(ht)


def paper_table(metrics: dict, train_manifest: dict) -> tuple[list[str], list[list[str]]]:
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
        rows.insert(3, ["NMPC per control step, IPOPT on the same problem (ms)",
                        f"{PAPER['nmpc_ms']:g} (SNOPT)",
                        f"{ip['step_time_median_us'] / 1e3:.3f}"])
        rows.append(["compute reduction hybrid vs IPOPT-NMPC (%)", f"{PAPER['compute_reduction_pct']:g}",
                     f"{metrics['compute_reduction_vs_ipopt_pct']:.3f}"])
    return ["quantity", "paper", "this run"], rows


def report_key(train_key: str, evaluate_key: str, dagger_key: str | None = None) -> str:
    key = {"train": train_key, "evaluate": evaluate_key, "version": __version__}
    if dagger_key is not None:
        key["dagger"] = dagger_key
    return content_hash(key)


def population_goals(pop: dict, rounds: list[dict] | None = None) -> list[tuple[str, str, bool]]:
    """Issue 9's population goals, recomputed from the cells: (goal, measured, met)."""
    from exo.population import goals as measure

    g = measure(pop["cells"], pop["controllers"])
    out = []
    if g.get("nmpc_stable_cells") == 0:
        return [("NMPC stable on some population cell (the goals compare against it)",
                 "0 cells", False)]
    if "hybrid_stable_share_pct" in g:
        out.append(("hybrid stable on 100 % of the cells where NMPC is stable",
                    f"{g['hybrid_stable_where_nmpc_stable']}/{g['nmpc_stable_cells']} "
                    f"({g['hybrid_stable_share_pct']:.1f} %)", g["hybrid_stable_share_pct"] >= 100))
    if "nmpc-dnn_stable_share_pct" in g:
        out.append(("NMPC-DNN stable on ≥ 95 % of the cells where NMPC is stable",
                    f"{g['nmpc-dnn_stable_where_nmpc_stable']}/{g['nmpc_stable_cells']} "
                    f"({g['nmpc-dnn_stable_share_pct']:.1f} %)", g["nmpc-dnn_stable_share_pct"] >= 95))
    if "hybrid_over_nmpc_pi_worst" in g:
        worst = g["hybrid_over_nmpc_pi_worst"]
        out.append(("hybrid RMS(T_int − T_intd) ≤ 1.5 × NMPC + PI's on every stable cell, "
                    "every joint",
                    f"worst ratio {' / '.join(f'{x:.2f}' for x in worst)} (median "
                    f"{' / '.join(f'{x:.2f}' for x in g['hybrid_over_nmpc_pi_median'])}); "
                    f"{g['hybrid_over_nmpc_pi_cells_above_1_5']} of "
                    f"{g['hybrid_over_nmpc_pi_cells']} cells above 1.5",
                    g["hybrid_over_nmpc_pi_cells_above_1_5"] == 0))
    return out


def round_goals(summary: dict, pop: dict) -> list[dict]:
    """Per DAgger round, the population goals measured with that round's learned cells and
    the final evaluation's NMPC and NMPC + PI cells (the same cells, model-independent)."""
    from exo.population import goals as measure

    out = []
    for r in summary["rounds"]:
        cells = {c["cell"]: c["controllers"] for c in r.get("cells", [])}
        if not cells:
            out.append({})
            continue
        merged = [{**c, "controllers": {**c["controllers"], **cells.get(c["cell"], {})}}
                  for c in pop["cells"]]
        out.append(measure(merged, pop["controllers"]))
    return out


def fig_dagger(rounds: list[dict], per_round: list[dict], path: Path) -> None:
    """Per DAgger round: the learned controllers' stable and within-bounds cells, and the
    hybrid's worst and median error over NMPC + PI's per joint."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    r = np.array([x["round"] for x in rounds])
    total = rounds[0]["envelope"][next(iter(rounds[0]["envelope"]))]["cells"]
    for ax, key, title in ((axes[0], "stable_cells", "stable cells"),
                           (axes[1], "within_bounds_cells", "cells within bounds")):
        for k, (name, colour) in enumerate((("hybrid", "C0"), ("nmpc-dnn", "C1"))):
            env = [x["envelope"].get(name) for x in rounds]
            if all(env):
                ax.plot(r + 0.04 * (k - 0.5), [e[key] for e in env], "o-", color=colour,
                        label=LABELS[name])
        ax.set_ylim(-0.5, total * 1.05)
        ax.set_ylabel(f"of {total} cells")
        ax.set_title(title, fontsize=9)
    for j, joint in enumerate(JOINTS):
        worst = [g.get("hybrid_over_nmpc_pi_worst", [np.nan] * 3)[j] for g in per_round]
        med = [g.get("hybrid_over_nmpc_pi_median", [np.nan] * 3)[j] for g in per_round]
        axes[2].plot(r, worst, "o-", color=f"C{j + 2}", label=f"{joint}, worst cell")
        axes[2].plot(r, med, "s:", color=f"C{j + 2}", label=f"{joint}, median")
    axes[2].axhline(1.5, color="k", lw=0.8, ls="--", label="goal ≤ 1.5")
    axes[2].set_yscale("log")
    from matplotlib.ticker import NullFormatter

    ticks = [0.1, 0.2, 0.5, 1, 1.5, 2, 3, 5, 10]
    axes[2].set_yticks(ticks, [f"{t:g}" for t in ticks])
    axes[2].yaxis.set_minor_formatter(NullFormatter())
    axes[2].set_ylabel("ratio (≤ 1: the hybrid is better)")
    for x, g in zip(r, per_round, strict=True):  # the goal's count: cells above 1.5
        if "hybrid_over_nmpc_pi_cells_above_1_5" in g:
            axes[2].annotate(f"{g['hybrid_over_nmpc_pi_cells_above_1_5']} cells > 1.5", (x, 1.5),
                             textcoords="offset points", xytext=(0, 4), ha="center", fontsize=6)
    axes[2].set_title("hybrid ÷ NMPC + PI, RMS(T_int − T_intd)", fontsize=9)
    for ax in axes:
        ax.set_xticks(r)
        ax.set_xlabel("DAgger round (0: exo train's model)")
        ax.legend(fontsize=6)
    fig.suptitle("Robustness envelope per DAgger round", fontsize=10, y=1.03)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)


def dagger_blocks(summary: dict, pop: dict, figure: bool = True) -> list[tuple]:
    """The report's DAgger section: a table per round and the envelope figure."""
    rows = []
    for r, g in zip(summary["rounds"], round_goals(summary, pop), strict=True):
        env = r.get("envelope", {})

        def cells_of(name, env=env):
            e = env.get(name)
            return f"{e['stable_cells']} / {e['within_bounds_cells']}" if e else "—"

        worst = g.get("hybrid_over_nmpc_pi_worst")
        ratio = (f"{' / '.join(f'{x:.2f}' for x in worst)} "
                 f"({g['hybrid_over_nmpc_pi_cells_above_1_5']} cells > 1.5)") if worst else "—"
        if "final_train_mse_pct" not in r and Path(r["model"], "manifest.json").is_file():
            r = {**json.loads(Path(r["model"], "manifest.json").read_text()), **r}  # round 0
        rows.append([str(r["round"]), f"{r['samples']:,}" if "samples" in r else "—",
                     (f"{r['final_train_mse_pct']:.4f} / {r['final_val_mse_pct']:.4f}"
                      if "final_train_mse_pct" in r else "—"),
                     cells_of("hybrid"), cells_of("nmpc-dnn"), ratio])
    return [("h2", f"DAgger ({summary['controller']} drives, the NMPC labels)"),
            ("p", "Round 0 is exo train's model (on the gen-data set); each round adds the "
                  "states its predecessor's controller visited, labelled by the expert, and "
                  "retrains warm-started. "
                  "Cells: stable / within bounds, of the population's. Validation MSE from "
                  "round 1 on includes the rounds' own held-out runs (states the learner "
                  "visited, harder than the expert's)."),
            ("table", ["round", "samples added", "train / val MSE %", "hybrid cells",
                       "NMPC-DNN cells", "hybrid ÷ NMPC + PI, worst cell a / k / h"], rows),
            *([("img", "dagger_rounds.png", "robustness envelope per DAgger round")] if figure
              else [("p", "The rounds were not evaluated on the population "
                          "(dagger.evaluate_rounds: false).")])]


def run(*, train_folder: Path, evaluate_folder: Path, dagger_folder: Path | None = None,
        root: Path | None = None, force: bool = False) -> tuple[Path, dict]:
    history = json.loads((train_folder / "history.json").read_text())
    tman = json.loads((train_folder / "manifest.json").read_text())
    metrics = json.loads((evaluate_folder / "metrics.json").read_text())
    results = evaluate_folder / "results.h5"
    dagger = None
    if dagger_folder is not None:
        dagger = json.loads((dagger_folder / "summary.json").read_text())
        dagger["key"] = json.loads((dagger_folder / "manifest.json").read_text())["key"]
    key = report_key(tman["key"], metrics["key"], dagger["key"] if dagger else None)
    final = stage_dir("report", key, root)
    found = check_cached(final)
    if found.manifest is not None and not force:
        return final, found.manifest
    ensure_writable(final.parent)
    runs = {k: read_group(results, f"unseen/{k}") for k in ("nmpc", "nmpc-dnn", "hybrid", "none")}
    hy = metrics["controllers"]["hybrid"]

    def build(tmp: Path) -> dict:
        fig_training(history, tmp / "fig4_training_mse.png")
        title = case_title(metrics["case"])
        cfg_name = metrics.get("config_name", "?")
        expected = cfg_name != "smoke"  # the smoke config is shrunken: goals not expected
        fig_tracking(runs, tmp / "fig5_tracking.png", title)
        fig_split(runs["hybrid"], tmp / "fig6_hybrid_split.png", title)
        fig_states(runs["hybrid"], tmp / "fig7_robot_states.png", title)
        fig_human(runs["hybrid"], runs["none"], hy.get("human_torque_reduction_pct", [np.nan] * 3),
                  tmp / "fig8_human_torque.png", title)
        pop = metrics["population"]
        fig_population(pop, "cycle", tmp / "population_cycle_time.png")
        fig_population(pop, "disturbance", tmp / "population_disturbance.png")
        case = metrics["case"]
        head, rows = paper_table(metrics, tman)
        blocks: list[tuple] = [
            ("p", f"Unseen case: {case['mass']:g} kg / {case['height']:g} m, squat cycle "
                  f"{case['cycle_time']:g} s × {case['n_cycles']}, held-out trajectory "
                  f"{case['trajectory']}, control step {case['control_step'] * 1e3:g} ms, "
                  f"disturbance {'on' if case['disturbance'] else 'off'}. Timings on "
                  f"{metrics['cpu']} ({metrics['kernels']} kernels), measured in one run."),
            ("p", f"Made by exo {__version__} from the artifacts train/{tman['key']} (dataset "
                  f"{tman.get('dataset_hash')}) and evaluate/{metrics['key']} (model "
                  f"{metrics.get('model_hash')}); config: {metrics.get('config_name', '?')}."),
            ("h2", "Paper vs this run"), ("table", head, rows),
            ("h2", "Goals"),
            *([] if expected else [("p", f"This is the '{cfg_name}' config, a shrunken run (few "
                                         "bodies, few epochs) for tests and a first look: it is "
                                         "not expected to meet the paper's goals; "
                                         "`make reproduce` runs the paper's.")]),
            ("table", ["goal", "measured", "met"],
             [[g, m, "yes" if ok else ("NO" if expected else "no (not expected here)")]
              for g, m, ok in goals(metrics, tman)]),
            ("h2", "Per controller (unseen case)"),
        ]
        crow = []
        for name in [k for k in LABELS if k in metrics["controllers"] and k != "none"]:
            m = metrics["controllers"][name]
            crow.append([LABELS[name], m["outcome"] if m["outcome"] == "ok" else f"diverged: {m['reason']}",
                         _triple(m, "rms_tracking_error", 1, ".2f"),
                         _triple(m, "human_torque_reduction_pct", 1, ".1f"),
                         f"{m.get('step_time_median_us', float('nan')):.2f}",
                         f"{m.get('step_time_p95_us', float('nan')):.2f}"])
        blocks.append(("table", ["controller", "outcome", "RMS(T_int−T_intd) N·m a/k/h",
                                 "human torque reduction % a/k/h", "step µs median", "step µs p95"], crow))
        if "rms_dnn_part" in hy:
            blocks.append(("p", "Hybrid torque split, RMS N·m (ankle / knee / hip): DNN "
                           + " / ".join(f"{x:.1f}" for x in hy["rms_dnn_part"]) + "; P "
                           + " / ".join(f"{x:.2f}" for x in hy["rms_p_part"]) + "; I "
                           + " / ".join(f"{x:.2f}" for x in hy["rms_i_part"]) + "."))
        for fig, alt in (("fig4_training_mse.png", "training MSE"), ("fig5_tracking.png", "tracking"),
                         ("fig6_hybrid_split.png", "hybrid split"), ("fig7_robot_states.png", "robot states"),
                         ("fig8_human_torque.png", "human torque")):
            blocks.append(("img", fig, alt))
        b = pop["error_bounds"]
        blocks.append(("h2", "Population (SPEC §9)"))
        blocks.append(("p", f"{len(pop['cells'])} cells (bodies × cycle time, bodies × "
                            f"disturbance scale), {pop['tasks']} runs per controller over the "
                            f"held-out trajectories. A cell is stable when none of its runs "
                            f"diverged, and within bounds when every run's RMS(T_int − T_intd) "
                            f"is at most {b[0]:.0%} / {b[1]:.0%} / {b[2]:.0%} of RMS(T_intd) at "
                            f"ankle / knee / hip. Error figures stand on the stable cells only; "
                            f"diverged runs are counted, never averaged."))
        blocks.append(("table", ENVELOPE_HEAD, envelope_rows(pop)))
        pgoals = population_goals(pop)
        if pgoals:
            blocks.append(("p", "Population goals (issue 9: learned controllers that hold "
                                "across the adult population):"))
            blocks.append(("table", ["goal", "measured", "met"],
                           [[g, m, "yes" if ok else "NO"] for g, m, ok in pgoals]))
        if dagger is not None:
            evaluated = all("envelope" in r for r in dagger["rounds"])
            if evaluated:
                fig_dagger(dagger["rounds"], round_goals(dagger, pop), tmp / "dagger_rounds.png")
            blocks.extend(dagger_blocks(dagger, pop, evaluated))
        blocks.append(("img", "population_cycle_time.png", "robustness map, bodies × cycle time"))
        blocks.append(("img", "population_disturbance.png", "robustness map, bodies × disturbance"))
        div = [[f"{c['height']:.2f} m / BMI {c['bmi']:g}", f"{c['cycle_time']:g}",
                f"{c['disturbance_scale']:g}", LABELS[name], "; ".join(m["diverged_runs"])]
               for c in pop["cells"] for name, m in c["controllers"].items() if m["diverged"]]
        if div:
            blocks.append(("h2", "Diverged runs"))
            blocks.append(("table", ["body", "cycle s", "disturbance ×", "controller", "runs"],
                           div))
        md, ht = _render(blocks, "exo report — Hybrid NMPC-DNN-PI, paper vs this run", tmp)
        (tmp / "report.md").write_text(md)
        (tmp / "report.html").write_text(ht)
        (tmp / "table.json").write_text(json.dumps({"head": head, "rows": rows,
                                                    "goals": goals(metrics, tman),
                                                    "population_goals": pgoals,
                                                    "goals_expected": expected,
                                                    "config_name": cfg_name}, indent=2))
        return {"report": "report.md"}

    manifest = publish(final, "report", key, build, replaced=found.damage,
                       upstream={"train": tman["key"], "evaluate": metrics["key"],
                                 **({"dagger": dagger["key"]} if dagger else {}),
                                 "dataset": tman.get("dataset_hash"),
                                 "model": metrics.get("model_hash")})
    return final, manifest
