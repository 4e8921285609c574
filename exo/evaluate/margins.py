"""Robustness margins (``world.study.margins``; docs/results.md, "Margins").

On a fixed subset of the population (its heights × BMIs, one 1.75 s squat of the first
held-out trajectory each, the disturbance at scale 1, the evaluation's control step), in the
config's world with one actuation or strap setting changed at a time, count per controller
the cells within the population's bounds.  The margin is the largest loop delay (steps) and
actuator lag (ms), and the smallest strap stiffness factor, at which a controller still
holds ≥ 95 % of the cells, every easier setting included.  The controllers know the delay
and the lag they run with (their nominal actuator is the config's); the straps' stiffness
is the world's, drawn ±15 % around the factor, and the controllers keep the nominal one.
"""

from __future__ import annotations

from pathlib import Path

from exo.core.parallel import Executor
from exo.core.progress import SILENT, Progress
from exo.evaluate.population import run
from exo.pipeline.load import ExoConfig, apply_overrides, resolved_dict, validate

SWEEPS = (("delay", (0, 1, 2, 3), "steps"),  # 4 is past the paper expert's 3-step horizon
          ("lag", (3.0, 8.0, 15.0, 25.0), "ms"),
          ("stiffness", (1.0, 0.7, 0.5, 0.3), "× nominal"))
"""Each sweep's name, its settings from easy to hard, and their unit."""

SHARE = 0.95
"""The share of the subset's cells a controller must hold at a setting."""

CYCLE_TIME, DISTURBANCE_SCALE = 1.75, 1.0
"""The subset's one squat per body (of the first held-out trajectory)."""


def setting(kind: str, value: float) -> list[str]:
    """The config overrides of one sweep's setting."""
    if kind == "delay":
        return [f"world.actuation.delay_steps={int(value)}"]
    if kind == "lag":
        return [f"world.actuation.lag={value / 1e3}"]
    lo, hi = 0.85 * value, 1.15 * value  # the worn straps: ±15 % around the factor
    return [f"world.straps.stiffness_factor={{uniform: [{lo:g}, {hi:g}]}}"]


def subset(cfg: ExoConfig, names) -> ExoConfig:
    """``cfg``'s population cut to the margins' subset, run by ``names``."""
    pop = cfg.evaluation.population.model_copy(update={
        "cycle_times": [], "disturbance_scales": [DISTURBANCE_SCALE],
        "base_cycle_time": CYCLE_TIME, "base_disturbance_scale": DISTURBANCE_SCALE,
        "trajectories": [cfg.trajectories.n_train], "controllers": list(names)})
    return cfg.model_copy(update={"evaluation": cfg.evaluation.model_copy(
        update={"population": pop})})


def margin(values, counts, cells: int) -> float | None:
    """The last of ``values`` (from easy to hard) up to which every count holds ≥
    :data:`SHARE` of ``cells``; None when the first does not."""
    best = None
    for v, c in zip(values, counts, strict=True):
        if c < SHARE * cells:
            break
        best = v
    return best


def margins_study(cfg: ExoConfig, policy, input_set: str | None, work: Path,
                  executor: Executor | int | None = None, progress: Progress = SILENT) -> dict:
    """Every sweep's cells within bounds per controller and setting, and each controller's
    margin (module doc); each setting's runs resume from their own saved tasks under
    ``work``."""
    names = list(cfg.world.study.margin_controllers or cfg.evaluation.population.controllers)
    pop = cfg.evaluation.population
    cells = len(pop.heights) * len(pop.bmi)
    tree = resolved_dict(cfg)
    sweeps = {}
    for kind, values, unit in SWEEPS:
        within: dict[str, list[int]] = {name: [] for name in names}
        for v in values:  # each setting's runs kept under its own value
            res = run(subset(validate(apply_overrides(tree, setting(kind, v))), names), policy,
                      input_set, work / f"margins-{kind}-{v:g}", executor, progress,
                      f"margins: {kind} {v:g} {unit}")
            for name in names:
                within[name].append(res["envelope"][name]["within_bounds_cells"])
        sweeps[kind] = {"values": list(values), "unit": unit, "within_bounds_cells": within,
                        "margin": {name: margin(values, within[name], cells) for name in names}}
    return {"cells": cells, "share": SHARE, "trajectory": cfg.trajectories.n_train,
            "cycle_time": CYCLE_TIME,
            "disturbance_scale": DISTURBANCE_SCALE, "controllers": names, "sweeps": sweeps}
