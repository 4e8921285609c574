"""Peak memory and time per epoch of ``exo train`` in memory and streamed, on k copies of
the paper dataset (the measure of the trainer and the store, not of the data).

    python docs/train_memory.py K MODE     # K copies, MODE memory | stream; 3 epochs

Needs the paper dataset (``exo gen-data --config configs/paper.yaml``); trains into a
throw-away folder under the artifacts root and prints one JSON line: samples, load and
median epoch seconds, wall time, peak RSS (GB) and the final training MSE.
"""

from __future__ import annotations

import json
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

from exo.core.artifacts import artifacts_root
from exo.learn.training import train
from exo.pipeline.keys import dataset_path
from exo.pipeline.load import load_config


def main(k: int, mode: str) -> dict:
    paper = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
    cfg = load_config(paper, ["dnn.epochs=3", f"dnn.data={mode}"])
    ds = dataset_path(load_config(paper))
    root = Path(tempfile.mkdtemp(dir=artifacts_root(), prefix="bench-train-"))
    try:
        t0 = time.perf_counter()
        _, m = train(cfg, dataset=[ds] * k, root=root)
        return {"copies": k, "data": mode, "train_samples": m["train_samples"],
                "load_s": round(m["load_seconds"], 1),
                "epoch_s_median": round(m["epoch_seconds_median"], 2),
                "wall_s": round(time.perf_counter() - t0, 1),
                "peak_rss_gb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6, 2),
                "final_train_mse_pct": m["final_train_mse_pct"]}
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    print(json.dumps(main(int(sys.argv[1]), sys.argv[2])))
