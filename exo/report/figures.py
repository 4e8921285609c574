"""The report's figures, drawn from the evaluation's series and metrics (matplotlib, Agg).

Each ``fig_*`` function draws one PNG at ``path`` (the time plots of the unseen case return
their panels' geometry, :data:`Panels`, for the report's time cursor); the series are the
``results.h5`` groups of ``exo evaluate`` as dicts of arrays (``t``, ``T_int``, ...).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from exo.config.names import CONTROLLER_LABELS as LABELS
from exo.model.chain import JOINTS
from exo.report.paper import PAPER


def _plt():
    import matplotlib  # matplotlib only where a figure is drawn (slow to import)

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
    from matplotlib.ticker import MaxNLocator  # matplotlib only where a figure is drawn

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


Panels = list[tuple[float, float, float, float, float, float]]
"""A figure's time panels: each its box in figure fractions (x0, y0, x1, y1, from the
bottom left) and its time axis' limits (s), for a time cursor drawn over the PNG."""


def _per_joint(path: Path, title, draw, suptitle: str, ylabel: str = "N·m") -> Panels:
    """One panel per joint: ``draw(ax, j)`` plots, ``title(j, name)`` names the panel; one
    legend for the figure, below the panels.  Returns the panels (the PNG is the whole
    figure, so its fractions are the image's)."""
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
    panels = [(*a.get_position().extents, *a.get_xlim()) for a in ax]
    plt.close(fig)
    return panels


def fig_tracking(runs: dict[str, dict], path: Path, case: str) -> Panels:
    def draw(ax, j):
        ref = runs["hybrid"]
        ax.plot(ref["t"], ref["T_intd"][:, j], "k--", lw=1.4, label="desired $T_{int,d}$ (hybrid run)")
        for key, style in (("hybrid", "-"), ("nmpc-dnn", "-"), ("nmpc", ":")):
            if key in runs:
                ax.plot(runs[key]["t"], runs[key]["T_int"][:, j], style, lw=1,
                        label=f"$T_{{int}}$, {LABELS[key]}")

    return _per_joint(path, lambda j, name: f"{name}: interaction torque", draw,
               f"Fig. 5 — interaction torque against its desired value; {case}")


def fig_split(r: dict, path: Path, case: str) -> Panels:
    def draw(ax, j):
        ax.plot(r["t"], r["T_R"][:, j], "k", lw=1.4, label="robot torque $T_R$ (sum)")
        ax.plot(r["t"], r["O"][:, j], lw=1, label="network output O")
        ax.plot(r["t"], r["P"][:, j], lw=1, label="proportional part $K_P\\,ΔF$")
        ax.plot(r["t"], r["I"][:, j], lw=1, label="integral part $K_I\\,ΣΔF$")

    return _per_joint(path, lambda j, name: f"{name}: hybrid torque and its parts", draw,
               f"Fig. 6 — Hybrid NMPC-DNN-PI torque split; {case}")


def fig_states(r: dict, path: Path, case: str) -> Panels:
    def draw(ax, j):
        ax.plot(r["t"], np.degrees(r["theta_ref"][:, j]), "k--", lw=1.2, label="reference")
        ax.plot(r["t"], np.degrees(r["theta_h"][:, j]), lw=1.2, label="human")
        ax.plot(r["t"], np.degrees(r["theta_r"][:, j]), lw=1, label="robot")

    return _per_joint(path, lambda j, name: f"{name} angle", draw,
               f"Fig. 7 — joint angles under the hybrid; {case}", ylabel="deg")


def fig_human(r: dict, alone: dict, red: list[float], path: Path, case: str) -> Panels:
    def draw(ax, j):
        ax.plot(alone["t"], alone["T_H"][:, j], lw=1.2, label="human alone (no robot)")
        ax.plot(r["t"], r["T_H"][:, j], lw=1.2, label="with the hybrid-controlled robot")

    return _per_joint(path, lambda j, name: f"{name}: {_change(red[j])}", draw,
               f"Fig. 8 — human joint torque; {case}")


def map_grid(pop: dict, name: str, which: str):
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
    from matplotlib.colors import LogNorm  # matplotlib only where a figure is drawn

    plt = _plt()
    names = pop["controllers"]
    first = map_grid(pop, names[0], which)
    bodies, conds = first[0], first[1]
    fig, axes = plt.subplots(1, len(names), figsize=(2.2 * len(names) + 2.5, 0.32 * len(bodies) + 2.2),
                             sharey=True, squeeze=False)
    norm = LogNorm(vmin=0.1, vmax=10)
    im = None
    for ax, name in zip(axes[0], names, strict=True):
        _, _, grid, div = map_grid(pop, name, which)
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
    from matplotlib.ticker import NullFormatter  # matplotlib only where a figure is drawn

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


def fig_sensitivity(sens: dict, path: Path) -> None:
    """Cells within bounds per controller for each effect of the world alone (and the
    ideal world, and all effects together), as grouped bars."""
    plt = _plt()
    labels = list(sens["rows"])
    names = list(next(iter(sens["rows"].values())))
    fig, ax = plt.subplots(figsize=(max(7.0, 0.9 * len(labels) + 2), 4.2))
    width = 0.8 / len(names)
    x = np.arange(len(labels))
    for i, name in enumerate(names):
        vals = [sens["rows"][lab][name]["within_bounds_cells"] for lab in labels]
        bars = ax.bar(x + (i - (len(names) - 1) / 2) * width, vals, width, label=LABELS[name])
        ax.bar_label(bars, fontsize=7, padding=1)  # a zero is a number too, not a gap
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=30, ha="right")
    ax.set_ylim(0, 1.35 * sens["cells"] + 0.5)  # headroom for the legend
    ax.set_ylabel(f"cells within bounds (of {sens['cells']})")
    ax.set_title(f"Each effect alone — {sens['cells']} bodies, {sens['cycle_time']:g} s squat, "
                 f"disturbance × {sens['disturbance_scale']:g}")
    ax.legend(fontsize=8, ncol=min(len(names), 5), loc="upper center")
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def fig_margins(margins: dict, path: Path) -> None:
    """The robustness margins (exo.evaluate.margins): per sweep (loop delay, actuator lag, strap
    stiffness), the cells within bounds per controller at each setting, from easy to hard,
    with the 95 % line a margin is read at."""
    plt = _plt()
    sweeps = margins["sweeps"]
    cells = margins["cells"]
    fig, axes = plt.subplots(1, len(sweeps), figsize=(4.2 * len(sweeps), 3.8), sharey=True)
    for ax, (kind, sw) in zip(np.atleast_1d(axes), sweeps.items(), strict=True):
        x = np.arange(len(sw["values"]))
        names = list(sw["within_bounds_cells"])
        for i, name in enumerate(names):  # a small offset each, so equal counts stay apart
            off = (i - (len(names) - 1) / 2) * 0.012 * cells
            ax.plot(x, np.asarray(sw["within_bounds_cells"][name]) + off, marker="o", ms=4,
                    label=LABELS[name])
        ax.axhline(margins["share"] * cells, color="0.5", lw=0.8, ls="--")
        ax.set_xticks(x)
        ax.set_xticklabels([f"{v:g}" for v in sw["values"]])
        ax.set_xlabel(f"{kind}, {sw['unit']}")
        ax.set_ylim(-0.06 * cells - 0.5, 1.06 * cells + 0.5)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel(f"cells within bounds (of {cells})")
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Robustness margins — {cells} bodies, {margins['cycle_time']:g} s squat; "
                 f"dashed: {margins['share']:.0%} of the cells (lines offset slightly to stay "
                 "apart)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
