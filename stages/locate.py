"""Moved to :mod:`exo.pipeline` (kept until the CLI imports it from there)."""

from exo.pipeline import (  # noqa: F401
    base_model_folder,
    dagger_folder,
    dataset_path,
    evaluate_folder,
    model_folder,
    report_folder,
    require,
)
