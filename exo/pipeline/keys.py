"""The pipeline's keys and the locators of its artifacts (the stages are declared in
:mod:`exo.pipeline.stage_graph`).

Stages talk only through files; each finds its inputs from the resolved config alone::

    gen-data/<data_key>/dataset.h5 ─ content hash ─▶ train/<train_key>/  (DAgger's round 0)
        ─▶ dagger-round/<round_key>/dataset.h5 ─▶ train/<train_key>/ …   (dagger.rounds)
        ─▶ evaluate/<evaluate_key>/ ─▶ report/<report_key>/
    simulate/<key>/, export/<key>/ and certify/<key>/ stand beside them.

Adding a stage means a :class:`~exo.pipeline.stage.StageSpec` in :mod:`exo.pipeline.stage_graph` (its name,
the config it reads, what it ignores, its upstream stages, its reach rule, its command) and
a module under ``stages/`` that builds it through :meth:`~exo.pipeline.stage.StageSpec.open`; the
cache protocol itself is :mod:`exo.pipeline.stage`'s.  The locators below turn a missing or damaged
upstream artifact into one line naming the command that makes it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from exo.config.names import LEARNED
from exo.core.artifacts import check_cached
from exo.core.errors import ExoError, Hint
from exo.data.dataset import dataset_hash
from exo.native.cbuild import CSRC
from exo.net.policy import model_hash
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage_graph import (
    CERTIFY,
    DAGGER,
    DAGGER_ROUND,
    EVALUATE,
    GEN_DATA,
    REPORT,
    TRAIN,
)

# -- keys -------------------------------------------------------------------------------


def data_key(cfg: ExoConfig) -> str:
    """gen-data's key: the plant, the expert, the squats and the ``dataset`` section."""
    return GEN_DATA.key(cfg)


def train_key(cfg: ExoConfig, datasets: str | list[str], init: str | None = None) -> str:
    """The model's key: the ``dnn`` fields that change it, the content hash of every dataset
    it is fit to (joined by ``+``), the warm-start model's hash, the fused kernel's source."""
    data = datasets if isinstance(datasets, str) else "+".join(datasets)
    return TRAIN.key(cfg, dataset=data, init=init, kernel=kernel_source(cfg))


def kernel_source(cfg: ExoConfig) -> str | None:
    """With ``dnn.kernel: fused``, the SHA-256 of the kernel's C source (another source makes
    another model); None with torch's."""
    if cfg.dnn.kernel != "fused":
        return None
    return hashlib.sha256((CSRC / "mlpgrad.c").read_bytes()).hexdigest()[:16]


def round_key(cfg: ExoConfig, r: int, model: str, datasets: list[str]) -> str:
    """DAgger round ``r``'s dataset: the rollouts' config, the learner's hash, every earlier
    dataset's content hash."""
    return DAGGER_ROUND.key(cfg, round=r, model=model, datasets=datasets)


EVALUATE_FORMAT = 3
"""Bump when what an evaluation measures changes for the same config and model (2: T_R's
smoothness figures; NMPC + PI's disturbance estimate learns from the applied torque; 3: the
runs as OpenSim motions, recorded squats)."""


def summary_key(cfg: ExoConfig, models: list[str]) -> str:
    """The DAgger summary's key: what the evaluation reads, ``dagger``, every round's model."""
    return DAGGER.key(cfg, models=models, format=EVALUATE_FORMAT)


def evaluate_key(cfg: ExoConfig, model: Path, only: str | None = None) -> str:
    """The evaluation's key: what it reads (:data:`EVAL_READS`), the model's hash and, for
    one part alone (``exo evaluate --only``), which."""
    return EVALUATE.key(cfg, model=model_hash(model) if model else None, format=EVALUATE_FORMAT, only=only)


CERTIFY_FORMAT = 1
"""Bump when what a certificate holds changes for the same config and model."""


def certify_key(cfg: ExoConfig, model: str | None, design: str) -> str:
    """A certificate's key: what the evaluation reads, ``certify``, the model's hash (only
    when a learned controller is certified) and the design (fixed or sequential).  The cap
    ``certify.max_runs`` only fixes the sequential design's looks: a fixed certificate's
    key leaves it out."""
    if design == "fixed":
        ce = cfg.certify
        default = type(ce).model_fields["max_runs"].default
        cfg = cfg.model_copy(update={"certify": ce.model_copy(update={"max_runs": default})})
    return CERTIFY.key(cfg, model=model, design=design, format=CERTIFY_FORMAT)


REPORT_FORMAT = 5
"""Bump when the report's content changes (2: the expert per control step, 3: the certificate,
4: the animations, 5: the model's warnings in its header)."""


def report_key(cfg: ExoConfig, train_key: str, evaluate_key: str,
               dagger_key: str | None = None, certify_key: str | None = None) -> str:
    """The report's key: the upstream artifacts' keys and the ``report`` section (whether a
    missed goal reads as a failure changes the report's text)."""
    return REPORT.key(cfg, train=train_key, evaluate=evaluate_key, dagger=dagger_key,
                      certify=certify_key, format=REPORT_FORMAT)


def round_train_config(cfg: ExoConfig) -> ExoConfig:
    """The ``dnn`` of a DAgger round: the config's, with ``dagger.epochs`` epochs and
    Rprop's initial step ``dagger.rprop_lr``."""
    d = cfg.dagger
    return cfg.model_copy(update={"dnn": cfg.dnn.model_copy(
        update={"epochs": d.epochs, "rprop_lr": d.rprop_lr})})


# -- locating upstream artifacts --------------------------------------------------------


def require(path: Path, command: str) -> Path:
    """``path``, or a one-line error naming the pipeline command that makes it."""
    if not path.exists():
        raise ExoError(f"missing artifact {path}", hint=Hint(command))
    return path


def dataset_path(cfg: ExoConfig, root: Path | None = None) -> Path:
    """Where gen-data puts this config's dataset (it may not be there yet)."""
    return GEN_DATA.folder(data_key(cfg), root) / "dataset.h5"


def base_model_folder(cfg: ExoConfig, root: Path | None = None) -> Path:
    """``exo train``'s model (DAgger's round 0)."""
    ds = require(dataset_path(cfg, root), "gen-data")
    folder = TRAIN.folder(train_key(cfg, dataset_hash(ds)), root)
    require(folder / "manifest.json", "train")
    return folder


@dataclass(frozen=True)
class Round:
    """Where DAgger round ``round``'s artifacts are (or will be)."""

    round: int
    dataset: Path  # round 0: gen-data's
    model: Path


def chain(cfg: ExoConfig, dataset: Path, model: Path, root: Path | None = None) -> list[Round]:
    """Every DAgger round's artifacts, found from the config and round 0's; a missing or
    damaged one is a one-line error naming the command that makes it (``exo dagger``)."""
    rounds = [Round(0, dataset, model)]
    hashes = [dataset_hash(dataset)]
    tcfg = round_train_config(cfg)
    for r in range(1, cfg.dagger.rounds + 1):
        prev = rounds[-1].model
        _require_intact(prev)
        ds = DAGGER_ROUND.folder(round_key(cfg, r, model_hash(prev), hashes), root)
        _require_intact(ds)
        hashes.append(dataset_hash(ds / "dataset.h5"))
        m = TRAIN.folder(train_key(tcfg, hashes, model_hash(prev)), root)
        rounds.append(Round(r, ds / "dataset.h5", m))
    _require_intact(rounds[-1].model)
    return rounds


def _require_intact(folder: Path) -> None:
    """A finished artifact with its files intact (checksums verified), else one line."""
    found = check_cached(folder)
    if found.manifest is None:
        what = "damaged" if found.damage else "missing"
        raise ExoError(f"{what} artifact {folder} (the dagger stage rebuilds what is missing "
                       "or damaged)", hint=Hint("dagger"))


def model_folder(cfg: ExoConfig, root: Path | None = None) -> Path:
    """The model the later stages use: ``exo train``'s, or with ``dagger.rounds`` the last
    round's (``exo dagger``)."""
    base = base_model_folder(cfg, root)
    if cfg.dagger.rounds == 0:
        return base
    return chain(cfg, dataset_path(cfg, root), base, root)[-1].model


def dagger_folder(cfg: ExoConfig, root: Path | None = None) -> Path:
    """The DAgger summary of this config's rounds (every round found and intact)."""
    rounds = chain(cfg, dataset_path(cfg, root), base_model_folder(cfg, root), root)
    folder = DAGGER.folder(summary_key(cfg, [model_hash(r.model) for r in rounds]), root)
    return require(folder / "summary.json", "dagger").parent


def evaluate_folder(cfg: ExoConfig, model: Path, root: Path | None = None) -> Path:
    """The evaluation of ``model`` under this config."""
    folder = EVALUATE.folder(evaluate_key(cfg, model), root)
    require(folder / "metrics.json", "evaluate")
    return folder


def certify_folders(cfg: ExoConfig, model: Path, root: Path | None = None) -> list[Path]:
    """This config's certificates that are in the store (``exo certify --config FILE``,
    fixed design first, then ``--until-certified``'s)."""
    learned = bool(set(cfg.certify.controllers) & set(LEARNED))
    m = model_hash(model) if learned else None
    folders = [CERTIFY.folder(certify_key(cfg, m, design), root)
               for design in ("fixed", "sequential")]
    return [f for f in folders if check_cached(f).manifest is not None]


def report_folder(cfg: ExoConfig, root: Path | None = None) -> Path:
    """The report of this config's model and evaluation."""
    model = model_folder(cfg, root)
    ev = evaluate_folder(cfg, model, root)
    upstream = [model, ev] + ([dagger_folder(cfg, root)] if cfg.dagger.rounds > 0 else [None])
    keys = [json.loads((f / "manifest.json").read_text())["key"] if f else None for f in upstream]
    certs = "+".join(f.name for f in certify_folders(cfg, model, root)) or None
    folder = REPORT.folder(report_key(cfg, *keys, certs), root)
    require(folder / "report.html", "report")
    return folder
