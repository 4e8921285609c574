"""Robustness margins of the model-based controllers (docs/results.md, "Margins"), alone.

``exo evaluate`` measures them with ``world.study.margins: true`` (configs/realistic.yaml
does) and the report charts them; this script runs only the sweeps (exo.evaluate.margins) for the
controllers named, without a trained model, and prints the tables of docs/results.md.
Each setting's runs are kept under ``artifacts/margins/`` and reused when it runs again.

    .venv/bin/python docs/margins.py [--config configs/realistic.yaml] [--workers N] [NAME ...]
"""

from __future__ import annotations

import argparse
import hashlib
import json

from exo.core.artifacts import artifacts_root
from exo.evaluate.margins import SHARE, margins_study
from exo.pipeline.load import load_config


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/realistic.yaml")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("names", nargs="*",
                    default=["nmpc", "nmpc+pi", "lqr", "ff", "coupled", "coupled+pi"])
    args = ap.parse_args()
    cfg = load_config(args.config, [f"world.study.margin_controllers=[{', '.join(args.names)}]"])
    if cfg.world is None:
        raise SystemExit(f"{args.config}: no world: section to vary")
    key = hashlib.sha256(json.dumps(cfg.model_dump(mode="json"), sort_keys=True).encode()
                         ).hexdigest()[:16]
    m = margins_study(cfg, None, None, artifacts_root() / "margins" / key, args.workers)
    print(f"cells within bounds of {m['cells']} (margin: the last setting holding ≥ "
          f"{SHARE:.0%} with every easier one)\n")
    for kind, sw in m["sweeps"].items():
        values = sw["values"]
        print(f"| controller | {' | '.join(f'{kind} {v:g}' for v in values)} | margin, "
              f"{sw['unit']} |")
        print("|---" * (len(values) + 2) + "|")
        for name in m["controllers"]:
            best = sw["margin"][name]
            print(f"| {name} | {' | '.join(str(c) for c in sw['within_bounds_cells'][name])} | "
                  f"{'—' if best is None else f'{best:g}'} |")
        print()


if __name__ == "__main__":
    main()
