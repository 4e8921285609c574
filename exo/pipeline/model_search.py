"""Which trained model a learned controller uses when the config's own is not in the store.

``exo simulate --controller hybrid --set robot.masses=[2,3,4]`` changes the plant, so the
config's dataset key (and with it its model's) moves: there is no model trained for that
plant.  The model is still usable (with the one-line "trained for another plant" warning of
:func:`exo.net.policy.plant_warning`), so :func:`find_model` looks for it, in this order:

1. the config's own model (:func:`exo.pipeline.keys.model_folder`);
2. the model of the same config file without the command line's overrides (``base``);
3. any model in the store trained with the same ``dnn`` section and input set, the one
   whose plant differs least (then the newest);
4. not in this store (a new ``EXO_ARTIFACTS``) but in ``other`` (the default store):
   an error naming that folder to pass (``--model FOLDER``), never a silent cross-store read.

Silent, like the rest of the library: a found model comes with the note the CLI prints.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from exo.core.artifacts import MANIFEST, artifacts_root
from exo.core.errors import ExoError, Hint
from exo.net.policy import plant_differences, plant_of, trained_plant
from exo.pipeline.keys import model_folder
from exo.pipeline.load import ExoConfig
from exo.pipeline.stage_graph import TRAIN


@dataclass(frozen=True)
class Found:
    """A model folder, and why it is not the config's own (None: it is)."""

    folder: Path
    note: str | None = None


def _candidates(cfg: ExoConfig, root: Path) -> list[tuple[int, float, Path]]:
    """``(plant differences, -created, folder)`` of every published model under ``root``
    trained with ``cfg``'s ``dnn`` (the fields that change the model) and input set."""
    want = TRAIN.config(cfg).get("dnn", {})
    plant = plant_of(cfg.model_dump(mode="json"))
    out = []
    train = root / TRAIN.name
    if not train.is_dir():
        return out
    for folder in train.iterdir():
        if folder.name.startswith(".") or folder.name.endswith(".partial"):
            continue
        try:
            manifest = json.loads((folder / MANIFEST).read_text())
            meta = json.loads((folder / "model.json").read_text())
        except (OSError, ValueError):
            continue
        if not (folder / "model.pt").is_file() or meta.get("input_set") != cfg.dnn.inputs:
            continue
        dnn = (manifest.get("config") or {}).get("dnn") or {}
        if any(dnn.get(k) != v for k, v in want.items()):
            continue
        trained = trained_plant(meta)
        n = len(plant_differences(trained, plant)) if trained is not None else 99
        out.append((n, -(folder / MANIFEST).stat().st_mtime, folder))
    return sorted(out)


def _search(cfg: ExoConfig, base: Callable[[], ExoConfig | None], root: Path) -> Found | None:
    try:
        return Found(model_folder(cfg, root))
    except ExoError:
        pass
    b = base()
    if b is not None:
        try:
            folder = model_folder(b, root)
            return Found(folder, f"no model trained for this plant in {root}; using {folder}, "
                                 "the config file's own model (without the --set overrides)")
        except ExoError:
            pass
    found = _candidates(cfg, root)
    if found:
        folder = found[0][2]
        return Found(folder, f"no model trained for this config in {root}; using {folder}, "
                             "the store's model of the same dnn section nearest this plant")
    return None


def find_model(cfg: ExoConfig, base: Callable[[], ExoConfig | None] = lambda: None,
               root: Path | None = None, other: Path | None = None) -> Found:
    """The model a learned controller of ``cfg`` uses (the module's docstring says which).

    ``base`` gives the config file without the overrides (None: there were none);
    ``other`` is a second store to name a model from (default: ``./artifacts`` when
    ``root`` is another folder).  No model at all: the config's own missing-artifact error
    (run gen-data and train, or pass ``--model``)."""
    root = Path(root) if root is not None else artifacts_root()
    hit = _search(cfg, base, root)
    if hit is not None:
        return hit
    try:
        model_folder(cfg, root)
    except ExoError as exc:
        first = exc
    other = Path(other) if other is not None else Path("artifacts")
    if other.is_dir() and other.resolve() != root.resolve():
        elsewhere = _search(cfg, base, other)
        if elsewhere is not None:
            hint = first.hint or Hint("gen-data")
            raise ExoError(f"{first.message} (no trained model for this config in {root}; "
                           f"another store, {other}, has one)",
                           hint=Hint(hint.command, instead="model",
                                     value=str(elsewhere.folder.resolve()))) from None
    hint = first.hint or Hint("gen-data")
    raise ExoError(first.message, hint=Hint(hint.command, instead="model")) from None
