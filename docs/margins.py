"""Robustness margins of the model-based controllers (docs/results.md, "Margins").

On a fixed 24-cell subset of the population (its 6 heights × 4 BMIs, one 1.75 s squat of
held-out trajectory 25 each, the disturbance at scale 1, 2 ms), in the config's world with
one actuation or strap setting changed at a time, counts per controller the cells within the
population's bounds.  The margin is the largest loop delay (steps) and actuator lag (ms),
and the smallest strap stiffness factor, at which a controller still holds ≥ 95 % of the
cells (23 of 24), every smaller setting included.  The controllers know the delay and the
lag they run with (their nominal actuator is the config's); the straps' stiffness is the
world's, drawn around the factor, and the controllers keep the nominal one.

    .venv/bin/python docs/margins.py [--config configs/realistic.yaml] [--workers N] [NAME ...]

It takes about 10 minutes on 2 cores (the coupled NMPC runs in the Python loop).  Each
setting's runs are kept under ``artifacts/margins/`` and reused when the script runs again.
"""

from __future__ import annotations

import argparse
import hashlib
import json

from exo.artifacts import artifacts_root
from exo.config import load_config
from exo.population import run

DELAYS = (0, 1, 2, 3)  # 4 is past the paper expert's 3-step horizon: refused
LAGS_MS = (3.0, 8.0, 15.0, 25.0)
STIFFNESS = (1.0, 0.7, 0.5, 0.3)
SHARE = 0.95


def subset(cfg, names):
    pop = cfg.evaluation.population.model_copy(update={
        "cycle_times": [], "disturbance_scales": [1.0], "base_cycle_time": 1.75,
        "base_disturbance_scale": 1.0, "trajectories": [25], "controllers": list(names)})
    return cfg.model_copy(update={"evaluation": cfg.evaluation.model_copy(
        update={"population": pop})})


def setting(kind: str, value: float) -> list[str]:
    """The overrides of one row's setting."""
    if kind == "delay":
        return [f"world.actuation.delay_steps={int(value)}"]
    if kind == "lag":
        return [f"world.actuation.lag={value / 1e3}"]
    lo, hi = 0.85 * value, 1.15 * value  # the worn straps: ±15 % around the factor
    return [f"world.straps.stiffness_factor={{uniform: [{lo:g}, {hi:g}]}}"]


def within(cfg, workers) -> dict[str, int]:
    key = hashlib.sha256(json.dumps(cfg.model_dump(mode="json"), sort_keys=True).encode()
                         ).hexdigest()[:16]
    res = run(cfg, None, None, artifacts_root() / "margins" / key, workers)
    return {n: e["within_bounds_cells"] for n, e in res["envelope"].items()}


def margin(values, counts, cells: int) -> str:
    """The last value of ``values`` (ordered from easy to hard) up to which every count holds
    ≥ SHARE of ``cells``; "—" when the first does not."""
    best = "—"
    for v, c in zip(values, counts, strict=True):
        if c < SHARE * cells:
            break
        best = f"{v:g}"
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/realistic.yaml")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("names", nargs="*",
                    default=["nmpc", "nmpc+pi", "lqr", "ff", "coupled", "coupled+pi"])
    args = ap.parse_args()
    base = load_config(args.config)
    if base.world is None:
        raise SystemExit(f"{args.config}: no world: section to vary")
    cells = len(base.evaluation.population.heights) * len(base.evaluation.population.bmi)
    rows = {}
    for kind, values in (("delay", DELAYS), ("lag", LAGS_MS), ("stiffness", STIFFNESS)):
        rows[kind] = [within(subset(load_config(args.config, setting(kind, v)), args.names),
                             args.workers) for v in values]
    print(f"cells within bounds of {cells} (margin: the last setting holding ≥ "
          f"{SHARE:.0%} with every easier one)\n")
    for kind, values, unit in (("delay", DELAYS, "steps"), ("lag", LAGS_MS, "ms"),
                               ("stiffness", STIFFNESS, "× nominal")):
        print(f"| controller | {' | '.join(f'{kind} {v:g}' for v in values)} | margin, {unit} |")
        print("|---" * (len(values) + 2) + "|")
        for name in args.names:
            counts = [r[name] for r in rows[kind]]
            print(f"| {name} | {' | '.join(str(c) for c in counts)} | "
                  f"{margin(values, counts, cells)} |")
        print()


if __name__ == "__main__":
    main()
