"""The NMPC-imitating network (Section 3.3): architecture, scaling, saving, fast inference.

A feed-forward net ``x → tanh(W₁x+b₁) → … → W_L h + b_L`` (tanh is the bipolar sigmoid up
to a factor 2 in the weights).  Inputs and outputs are scaled to ``[−1, 1]`` column by
column with the training split's min and max: ``x_s = 2 (x − lo) / (hi − lo) − 1``.

A saved model is a folder::

    model.pt     the torch ``state_dict`` only (tensors; loads with ``weights_only=True``)
    model.json   architecture, input/output names, scalers, dataset hash, training config

Inference for the controller does not need torch: :class:`NumpyPolicy` evaluates the same
function in numpy, and :func:`compile_policy` generates it as C with CasADi (a few µs per
call, see ``exo bench``).
"""

from __future__ import annotations

import errno
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo.config.names import INPUT_SETS
from exo.core.errors import ExoError, Hint
from exo.model.chain import JOINTS
from exo.native.layout import OBS

OUTPUT_FIELDS = ("T_R",)
FIELD_OBS = {"theta_r": "theta", "dtheta_r": "dtheta", "T_int": "tint", "T_intd": "tintd",
             "T_R_prev": "tr_prev", "body": "body", "control_step": "step"}
"""Each input field's place in the controller's observation (:data:`exo.native.layout.OBS`)."""
_COLUMNS = {"body": ("mass", "height"), "control_step": ("control_step",)}


def column_names(fields: tuple[str, ...]) -> list[str]:
    """One name per input column: ``theta_r[ankle]`` …, ``mass``, ``height``, ``control_step``."""
    return [c for f in fields for c in _COLUMNS.get(f, [f"{f}[{j}]" for j in JOINTS])]


def input_width(input_set: str) -> int:
    return len(column_names(INPUT_SETS[input_set]))


def observation_index(input_set: str) -> slice | np.ndarray:
    """Where the set's inputs sit in the observation vector: a slice when they are its
    first entries (the paper's sets), else an index array."""
    idx = np.concatenate([np.arange(OBS.slice(FIELD_OBS[f]).start, OBS.slice(FIELD_OBS[f]).stop)
                          for f in INPUT_SETS[input_set]])
    if np.array_equal(idx, np.arange(len(idx))):
        return slice(0, len(idx))
    return idx


def input_matrix(fields: tuple[str, ...], columns: dict[str, np.ndarray], n: int,
                 dtype=np.float32) -> np.ndarray:
    """``(n, width)`` inputs from per-field arrays (``(n, 3)``, ``body`` ``(n, 2)``,
    ``control_step`` ``(n,)``)."""
    parts = [np.asarray(columns[f], dtype).reshape(n, -1) for f in fields]
    return np.ascontiguousarray(np.hstack(parts), dtype)


@dataclass(frozen=True)
class Scaler:
    """Affine map of each column to [−1, 1]: ``x_s = a x + b``."""

    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray, chunk: int = 1 << 20) -> Scaler:
        lo = np.full(x.shape[1], np.inf)
        hi = np.full(x.shape[1], -np.inf)
        for i in range(0, len(x), chunk):
            lo = np.minimum(lo, x[i:i + chunk].min(axis=0))
            hi = np.maximum(hi, x[i:i + chunk].max(axis=0))
        return cls.from_bounds(lo, hi)

    @classmethod
    def from_bounds(cls, lo: np.ndarray, hi: np.ndarray) -> Scaler:
        """The scaler of columns whose min and max are ``lo`` and ``hi``."""
        span = np.where(hi - lo > 1e-12, hi - lo, 1.0)  # a constant column maps to −1
        return cls(np.asarray(lo, np.float64), np.asarray(lo + span, np.float64))

    @property
    def a(self) -> np.ndarray:
        return 2.0 / (self.hi - self.lo)

    @property
    def b(self) -> np.ndarray:
        return -1.0 - self.a * self.lo

    def to_json(self) -> dict:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> Scaler:
        return cls(np.asarray(d["lo"], float), np.asarray(d["hi"], float))


def build_mlp(n_in: int, hidden: list[int], n_out: int):
    import torch.nn as nn  # torch only where a model is built: inference runs without it

    layers: list = []
    width = n_in
    for h in hidden:
        layers += [nn.Linear(width, h), nn.Tanh()]
        width = h
    layers.append(nn.Linear(width, n_out))
    return nn.Sequential(*layers)


def save_model(folder: Path, model, meta: dict) -> None:
    import torch  # torch only where a model is saved: inference runs without it

    folder.mkdir(parents=True, exist_ok=True)
    try:  # to a path, as always: the archive's bytes (and so the model's hash) depend on it
        torch.save({k: v.detach().cpu() for k, v in model.state_dict().items()}, folder / "model.pt")
    except RuntimeError as exc:  # torch's zip writer words a failed write so
        if shutil.disk_usage(folder).free < 1 << 20:
            raise OSError(errno.ENOSPC, f"{folder / 'model.pt'}: {exc}") from exc
        raise
    (folder / "model.json").write_text(json.dumps(meta, indent=2))


META_KEYS = ("inputs", "outputs", "hidden", "input_set", "input_scaler", "output_scaler")
RETRAIN = Hint(command="train", force=True, instead="model")
"""A damaged or mismatched model: retrain it, or pass another one."""


def read_meta(folder: Path) -> dict:
    """``model.json``, checked for what inference needs: every key present, the scalers as
    long as the input and output lists (one line naming the file otherwise)."""
    path = Path(folder) / "model.json"
    if not path.is_file():
        raise ExoError(f"{folder}: no model.json (not a model folder of the train stage)")
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        raise ExoError(f"{path}: not valid JSON (truncated or damaged)", hint=RETRAIN) from None
    if not isinstance(meta, dict):
        raise ExoError(f"{path}: not a model description (top level is not an object)",
                       hint=RETRAIN)
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise ExoError(f"{path}: missing {', '.join(missing)}", hint=RETRAIN)
    for key, names in (("input_scaler", "inputs"), ("output_scaler", "outputs")):
        sc = meta[key]
        n = len(meta[names])
        ok = isinstance(sc, dict) and all(
            isinstance(sc.get(side), list) and len(sc[side]) == n
            and all(isinstance(v, int | float) and np.isfinite(v) for v in sc[side])
            for side in ("lo", "hi"))
        if not ok:
            raise ExoError(f"{path}: {key} must hold lo and hi lists of {n} finite numbers, "
                           f"one per entry of {names}", hint=RETRAIN)
    return meta


def _widths(state: dict) -> str:
    """A state_dict's layer widths, ``in → hidden … → out`` (``?`` where it has none)."""
    shapes = [tuple(getattr(v, "shape", ())) for k, v in sorted(
        ((k, v) for k, v in state.items() if str(k).endswith(".weight")),
        key=lambda kv: int(str(kv[0]).split(".")[0]) if str(kv[0]).split(".")[0].isdigit() else 0)]
    shapes = [s for s in shapes if len(s) == 2]
    if not shapes:
        return "?"
    return " → ".join(map(str, [shapes[0][1], *(s[0] for s in shapes)]))


def load_model(folder: Path):
    """``(torch model, meta)`` from a model folder; the architecture is checked."""
    import torch  # torch only where a model is loaded: inference runs without it

    folder = Path(folder)
    meta = read_meta(folder)
    model = build_mlp(len(meta["inputs"]), meta["hidden"], len(meta["outputs"]))
    path = folder / "model.pt"
    if not path.is_file():
        raise ExoError(f"{path}: file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, ...
        what = "empty" if path.stat().st_size == 0 else "not a readable torch checkpoint"
        raise ExoError(f"{path}: {what} ({type(exc).__name__})", hint=RETRAIN) from None
    if not isinstance(state, dict):
        raise ExoError(f"{path}: not a state_dict", hint=RETRAIN)
    try:
        model.load_state_dict(state)
    except (RuntimeError, AttributeError, TypeError):
        want = " → ".join(map(str, [len(meta["inputs"]), *meta["hidden"], len(meta["outputs"])]))
        raise ExoError(f"{folder / 'model.pt'}: its weights are a {_widths(state)} network, "
                       f"model.json says {want}: the model's files disagree", hint=RETRAIN) from None
    model.eval()
    return model, meta
