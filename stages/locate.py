"""Where a config's upstream artifacts live, with one-line errors when one is missing.

Stages talk only through files; each finds its inputs from the resolved config alone:
``gen-data/<data_key>/dataset.h5`` → its content hash → ``train/<train_key>/`` →
``evaluate/<eval_key>/``.
"""

from __future__ import annotations

from pathlib import Path

from exo.artifacts import stage_dir
from exo.config import ExoConfig
from exo.errors import ExoError


def dataset_path(cfg: ExoConfig, root: Path | None = None) -> Path:
    from stages.gen_data import data_key

    return stage_dir("gen-data", data_key(cfg), root) / "dataset.h5"


def require(path: Path, command: str) -> Path:
    if not path.exists():
        raise ExoError(f"missing artifact {path}: run `{command}` first")
    return path


def base_model_folder(cfg: ExoConfig, root: Path | None = None,
                      config_path: str = "CONFIG") -> Path:
    """``exo train``'s model (DAgger's round 0)."""
    from stages.train import dataset_hash, train_key

    ds = require(dataset_path(cfg, root), f"exo gen-data --config {config_path}")
    folder = stage_dir("train", train_key(cfg, dataset_hash(ds)), root)
    require(folder / "manifest.json", f"exo train --config {config_path}")
    return folder


def model_folder(cfg: ExoConfig, root: Path | None = None, config_path: str = "CONFIG") -> Path:
    """The model the later stages use: ``exo train``'s, or with ``dagger.rounds`` the last
    round's (``exo dagger``)."""
    base = base_model_folder(cfg, root, config_path)
    if cfg.dagger.rounds == 0:
        return base
    from stages.dagger import chain

    return chain(cfg, dataset_path(cfg, root), base, root, config_path)[-1].model


def dagger_folder(cfg: ExoConfig, root: Path | None = None, config_path: str = "CONFIG") -> Path:
    from exo.policy import model_hash
    from stages.dagger import chain, summary_key

    rounds = chain(cfg, dataset_path(cfg, root), base_model_folder(cfg, root, config_path), root,
                   config_path)
    folder = stage_dir("dagger", summary_key(cfg, [model_hash(r.model) for r in rounds]), root)
    return require(folder / "summary.json", f"exo dagger --config {config_path}").parent


def evaluate_folder(cfg: ExoConfig, model: Path, root: Path | None = None,
                    config_path: str = "CONFIG") -> Path:
    from stages.evaluate import evaluate_key

    folder = stage_dir("evaluate", evaluate_key(cfg, model), root)
    require(folder / "metrics.json", f"exo evaluate --config {config_path}")
    return folder


def report_folder(cfg: ExoConfig, root: Path | None = None, config_path: str = "CONFIG") -> Path:
    import json

    from stages.report import report_key

    model = model_folder(cfg, root, config_path)
    ev = evaluate_folder(cfg, model, root, config_path)
    keys = [json.loads((f / "manifest.json").read_text())["key"] for f in (model, ev)]
    folder = stage_dir("report", report_key(*keys), root)
    require(folder / "report.html", f"exo report --config {config_path}")
    return folder
