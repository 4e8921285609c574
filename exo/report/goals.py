"""The goals of the reproduction, judged from the evaluation's metrics.

Each judgement is ``(goal, measured, met)``: what is asked, what this run measured (as
text), and whether it meets it; the numbers they compare with are :mod:`exo.report.paper`'s.
"""

from __future__ import annotations

import numpy as np

from exo.evaluate.population import goals as measure
from exo.report.paper import GOALS, PAPER
from exo.report.summaries import joints


def goals(metrics: dict, train_manifest: dict) -> list[tuple[str, str, bool]]:
    """The paper's goals on the unseen case, each as (goal, measured, met)."""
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
    out.extend(smoothness_goals({name: m for name, m in c.items()
                                 if "reversing_moves_pct" in m}, "on the unseen case"))
    if "step_time_median_us" in h:
        lim = GOALS["hybrid_step_us"]
        out.append((f"hybrid controller step ≤ {lim:g} µs median",
                    f"{h['step_time_median_us']:.2f} µs", h["step_time_median_us"] <= lim))
    return out


def smoothness_goals(worst: dict[str, dict], where: str) -> list[tuple[str, str, bool]]:
    """Per controller, T_R smooth: ``worst[name]`` holds the (worst) reversing-move and
    above-5-Hz power shares per joint (%), judged against :data:`exo.report.paper.GOALS`."""
    if not worst:
        return []
    rev_lim, hf_lim = GOALS["reversing_moves_pct"], GOALS["power_above_5hz_pct"]
    out = []
    for name, m in worst.items():
        rev, hf = m.get("reversing_moves_pct"), m.get("power_above_5hz_pct")
        if rev is None or hf is None:
            continue
        ok = bool(np.all(np.asarray(rev) <= rev_lim) and np.all(np.asarray(hf) <= hf_lim))
        out.append((f"{name}: reversing moves ≤ {rev_lim:g} % and power above 5 Hz ≤ "
                    f"{hf_lim:g} %, every joint, {where}",
                    f"reversing {joints(rev, '.1f')} %; above 5 Hz {joints(hf, '.1f')} %", ok))
    return out


def population_goals(pop: dict) -> list[tuple[str, str, bool]]:
    """The population goals (learned controllers that hold across the adult
    population), recomputed from the cells: (goal, measured, met)."""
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
    for tag, than in (("nmpc_pi", "NMPC + PI's"), ("nmpc", "the expert's (NMPC)")):
        if f"hybrid_over_{tag}_worst" in g:
            worst, median = (joints(g[f"hybrid_over_{tag}_{k}"]) for k in ("worst", "median"))
            above = g[f"hybrid_over_{tag}_cells_above_1_5"]
            out.append((f"hybrid RMS(T_int − T_intd) ≤ 1.5 × {than} on every stable cell, "
                        "every joint",
                        f"worst ratio {worst} (median {median}); {above} of "
                        f"{g[f'hybrid_over_{tag}_cells']} cells above 1.5", above == 0))
    env = pop.get("envelope", {})
    out.extend(smoothness_goals(
        {name: {"reversing_moves_pct": e.get("max_worst_reversing_moves_pct"),
                "power_above_5hz_pct": e.get("max_worst_power_above_5hz_pct")}
         for name, e in env.items()}, "on every stable population cell"))
    return out


def round_goals(summary: dict, pop: dict) -> list[dict]:
    """Per DAgger round, the population goals measured with that round's learned cells and
    the final evaluation's NMPC and NMPC + PI cells (the same cells, model-independent)."""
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
