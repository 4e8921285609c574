"""The trained network at inference: numpy, CasADi and hand-written C (no torch).

A model folder from ``exo train`` holds the torch ``state_dict`` and ``model.json``
(:mod:`exo.net.network`, the training side).  Here its layers are taken out as numpy arrays with
the input and output scalers folded into the first and last layer
(:class:`NumpyPolicy`); the same folded weights drive a CasADi expression
(:func:`policy_expression`, the reference of the C code and the interpreted fallback) and
the C kernels of ``csrc/policy.c`` (:class:`CPolicy`).  The same library holds Eq. 10's PI
step on any base torque (:class:`CPiLaw`, the PI baselines'), and the part of it that
``exo export`` copies into the exported controller (:func:`shared_c_source`).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import re
import warnings
from functools import cache
from pathlib import Path

import casadi as ca
import h5py
import numpy as np

from exo.config.schema import ExoConfig
from exo.core.errors import ExoError, Hint
from exo.native.cbuild import CSRC, load_library
from exo.native.layout import HYBRID_OUT, OBS, PI_PAR, c_header
from exo.net.network import Scaler, load_model, read_meta

POLICY_C = CSRC / "policy.c"
_SHARED_BEGIN, _SHARED_END = "/* exo:shared begin */", "/* exo:shared end */"


MODEL_PATHS = ("dataset",)
"""``model.json`` fields that name files by where they were (models trained before the
hash was made from content alone): never part of a model's hash; nor is an ``init`` that
is a path rather than a model hash (a warm start's, from then)."""

_HASH = re.compile(r"[0-9a-f]{16}")


def model_hash(model: Path) -> str:
    """A model folder's content hash, truncated: its ``model.pt`` and its ``model.json``
    read as JSON without :data:`MODEL_PATHS`, written back with sorted keys.  A model
    names its datasets and its warm start by their content hashes, so the same training
    in two stores (or under another ``EXO_ARTIFACTS``) is the same model; a ``model.json``
    that is not a JSON object is hashed as its bytes (a damaged file still has a hash, and
    loading it says what is wrong)."""
    folder = Path(model)
    raw = (folder / "model.json").read_bytes()
    try:
        meta = json.loads(raw)
    except ValueError:
        meta = None
    if isinstance(meta, dict):
        init = meta.get("init")
        if isinstance(init, str) and not _HASH.fullmatch(init):  # an older one's path
            meta = {**meta, "init": None}
        raw = json.dumps({k: v for k, v in meta.items() if k not in MODEL_PATHS},
                         sort_keys=True, separators=(",", ":")).encode()
    h = hashlib.sha256()
    h.update(raw)
    h.update((folder / "model.pt").read_bytes())
    return h.hexdigest()[:16]


def weights_from_state(state: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(W, b), …]`` in layer order from a Sequential's state_dict."""
    idx = sorted({int(k.split(".")[0]) for k in state})
    return [(np.asarray(state[f"{i}.weight"], np.float64), np.asarray(state[f"{i}.bias"], np.float64))
            for i in idx]


class NumpyPolicy:
    """Raw inputs → raw ``T_R`` in numpy float64, scalers folded into the first and last
    layers (``W₁ diag(a_x)``, ``(W_L h + b_L − b_y) / a_y``)."""

    def __init__(self, state: dict, meta: dict):
        layers = weights_from_state(state)
        sx, sy = Scaler.from_json(meta["input_scaler"]), Scaler.from_json(meta["output_scaler"])
        W0, b0 = layers[0]
        layers[0] = (W0 * sx.a[None, :], b0 + W0 @ sx.b)
        WL, bL = layers[-1]
        layers[-1] = (WL / sy.a[:, None], (bL - sy.b) / sy.a)
        self.layers = layers
        self.input_set: str | None = meta.get("input_set")
        self.input_scaler = sx
        self.envelope: dict | None = meta.get("input_envelope")
        """The training inputs' mean, whitening matrix and d² figures (runtime guard)."""

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, np.float64)
        for W, b in self.layers[:-1]:
            h = np.tanh(W @ h + b) if h.ndim == 1 else np.tanh(h @ W.T + b)
        W, b = self.layers[-1]
        return W @ h + b if h.ndim == 1 else h @ W.T + b


def policy_expression(layers, x):
    """The folded network as a CasADi expression of ``x`` (SX)."""
    h = x
    for W, b in layers[:-1]:
        h = ca.tanh(ca.mtimes(ca.DM(W), h) + ca.DM(b))
    W, b = layers[-1]
    return ca.mtimes(ca.DM(W), h) + ca.DM(b)


def policy_function(policy: NumpyPolicy) -> ca.Function:
    """``policy(x) -> T_R`` as a CasADi Function with the folded weights as constants."""
    n_in = policy.layers[0][0].shape[1]
    x = ca.SX.sym("x", n_in)
    return ca.Function("exo_policy", [x], [policy_expression(policy.layers, x)], ["x"], ["T_R"])


def shared_c_source() -> str:
    """The part of ``csrc/policy.c`` written for the export too (between its
    ``exo:shared`` markers): the network, the move bound and Eq. 10's PI step, in
    ``exo_real`` with ``EXO_SHARED`` entry points (see the file's head)."""
    text = POLICY_C.read_text()
    begin, end = text.find(_SHARED_BEGIN), text.find(_SHARED_END)
    if begin < 0 or end < begin:
        # the package's own file is broken: a bug, not an input error
        raise RuntimeError(f"{POLICY_C}: the exo:shared markers are missing or out of order")
    return text[begin + len(_SHARED_BEGIN):end].strip("\n") + "\n"


@cache
def policy_library() -> ctypes.CDLL:
    """``csrc/policy.c`` compiled (once per source, cached like the loop's kernels) and
    loaded, its functions' argument types set; needs a C compiler
    (:class:`exo.native.cbuild.CompilerMissing` otherwise).  Loaded like the kernels
    (:func:`exo.native.cbuild.load_library`): only from folders no one else can write and only
    when it matches its build record, rebuilt otherwise."""
    lib = load_library([], "policies", (POLICY_C,), c_header(OBS, PI_PAR, HYBRID_OUT))
    vp, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
    lib.exo_mlp_eval.argtypes = [vp, i, vp, vp, vp, vp]
    lib.exo_hybrid_step.argtypes = [vp, i, vp, vp, vp, vp, vp, vp, vp]
    lib.exo_mlp_limited.argtypes = [vp, i, vp, vp, vp, vp, d, vp]
    lib.exo_pi_step.argtypes = [vp] * 7
    lib.exo_guard.argtypes = [i, i, vp, vp, d]
    return lib


class CPolicy:
    """The folded network in hand-written C (``csrc/policy.c``), weights in arrays.

    ``x`` and ``y`` are the input and output buffers: fill ``x``, call, read ``y``.
    ``hybrid_step(par, s, prev, out)`` runs Eq. 10 on the same network, ``limited`` the
    network with the move bound (see policy.c)."""

    def __init__(self, policy: NumpyPolicy):
        lib = policy_library()
        self.sizes = np.array([policy.layers[0][0].shape[1]] + [W.shape[0] for W, _ in policy.layers],
                              np.int32)
        self.params = np.concatenate([np.concatenate([W.ravel(order="C"), b])
                                      for W, b in policy.layers])
        self.work = np.zeros(2 * int(self.sizes.max()))
        self.x = np.zeros(int(self.sizes[0]))
        self.y = np.zeros(int(self.sizes[-1]))
        self.n_layers = len(policy.layers)
        self._eval, self._hyb, self._lim = lib.exo_mlp_eval, lib.exo_hybrid_step, lib.exo_mlp_limited
        self.guard = lib.exo_guard
        self._p = (self.sizes.ctypes.data, self.params.ctypes.data, self.x.ctypes.data,
                   self.y.ctypes.data, self.work.ctypes.data)

    def __call__(self) -> None:
        sz, pr, x, y, w = self._p
        self._eval(sz, self.n_layers, pr, x, y, w)

    def hybrid_step(self, par_ptr: int, s_ptr: int, prev_ptr: int, out_ptr: int) -> None:
        sz, pr, x, _, w = self._p
        self._hyb(sz, self.n_layers, pr, x, par_ptr, s_ptr, prev_ptr, out_ptr, w)

    def limited(self, limit: float, prev_ptr: int) -> None:
        """The network, its output moved at most ``limit`` from ``prev`` (updated)."""
        sz, pr, x, y, w = self._p
        self._lim(sz, self.n_layers, pr, x, y, w, limit, prev_ptr)


class CPiLaw:
    """Eq. 10's PI step on a base torque in C (policy.c's ``exo_pi_step``, the hybrid's
    own): fill :attr:`O` and :attr:`tint`/:attr:`tintd`, call, read :attr:`out` (``T_R, O,
    P, I`` as :data:`HYBRID_OUT`, also by name in :attr:`views`); :attr:`s` is the running
    sum of ``e``.  ``par`` is laid out as :data:`PI_PAR`.  With ``bound_moves`` the C step
    applies the move bound too, from :attr:`prev` (the last ``T_R``, updated); without,
    the caller bounds the moves (the PI baselines do, in numpy)."""

    def __init__(self, par: np.ndarray, bound_moves: bool = False):
        self._f = policy_library().exo_pi_step
        self.par = np.array(par, float)
        self.O, self.s, self.prev, self.out = np.zeros(3), np.zeros(3), np.zeros(3), HYBRID_OUT.zeros()
        self.torques = np.zeros(6)
        """``(T_int, T_intd)``, N·m; :attr:`tint` and :attr:`tintd` are views."""
        self.tint, self.tintd = self.torques[0:3], self.torques[3:6]
        self.views = HYBRID_OUT.views(self.out)
        word = self.torques.itemsize
        self._args = (self.O.ctypes.data, self.torques.ctypes.data,
                      self.torques.ctypes.data + 3 * word, self.par.ctypes.data,
                      self.s.ctypes.data, self.prev.ctypes.data if bound_moves else None,
                      self.out.ctypes.data)

    def __call__(self) -> None:
        self._f(*self._args)


PLANT_SECTIONS = ("human", "robot", "straps", "nmpc")
"""What a network's mapping is learned for: the body model, the exoskeleton, the straps and
the expert it imitates (``model.json``'s ``plant``)."""


def plant_of(resolved: dict) -> dict:
    """The :data:`PLANT_SECTIONS` of a resolved config (less how the NMPC is solved)."""
    out = {k: resolved.get(k) for k in PLANT_SECTIONS}
    if isinstance(out.get("nmpc"), dict):
        out["nmpc"] = {k: v for k, v in out["nmpc"].items() if k != "solver"}
    return out


def _flat(d, prefix: str = "") -> dict:
    if not isinstance(d, dict):
        return {prefix: d}
    out = {}
    for k, v in d.items():
        out.update(_flat(v, f"{prefix}.{k}" if prefix else k))
    return out


def plant_differences(trained: dict, now: dict) -> list[str]:
    """``key: trained → now`` for every plant field that differs."""
    a, b = _flat(trained), _flat(now)
    return [f"{k}: {a.get(k)} → {b.get(k)}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]


def dataset_plant(path: Path) -> dict | None:
    """The plant a dataset's rollouts were made with (its config attribute), or None for
    a file without one (synthetic data) or no file."""
    try:
        with h5py.File(path, "r") as f:
            raw = f.attrs.get("config")
        return plant_of(json.loads(raw)) if raw else None
    except (OSError, ValueError):
        return None


def trained_plant(meta: dict) -> dict | None:
    """The plant a model was trained for: ``model.json``'s record, or for a model from
    before it was recorded, its first training dataset's config (when that file is there)."""
    if meta.get("plant") is not None:
        return meta["plant"]
    first = str(meta.get("dataset") or "").split(", ")[0]
    return dataset_plant(Path(first)) if first else None


_WARNED: set[tuple[str, str]] = set()


class PlantMismatch(UserWarning):
    """A model is used for another plant than the one it was trained for."""

    for_the_user = True  # the CLI shows it as one ``warning:`` line


def plant_warning(model: Path, cfg: ExoConfig, meta: dict | None = None) -> str | None:
    """The one line saying that ``model`` was trained for another plant than ``cfg``'s
    (what differs, the first three fields), or None when it was trained for this one (or
    its plant is not known).  The terminal shows it as a warning and every artifact the
    model feeds records it (simulate's summary.json, evaluate's metrics.json, the report's
    header, the certificate, the export's header)."""
    meta = read_meta(Path(model)) if meta is None else meta
    trained = trained_plant(meta)
    if trained is None:
        return None
    diff = plant_differences(trained, plant_of(cfg.model_dump(mode="json")))
    if not diff:
        return None
    return (f"{model}: trained for another plant ({'; '.join(diff[:3])}"
            f"{f'; {len(diff) - 3} more' if len(diff) > 3 else ''}): its torques were learned "
            "for that one; retrain on this config (exo gen-data, exo train) to trust them")


def warned(model: Path, text: str) -> None:
    """Count ``text`` about ``model`` as shown (a front end that said it in its own line):
    :func:`load_policy` does not warn it again in this process."""
    _WARNED.add((str(Path(model)), text))


def was_warned(text: str) -> bool:
    """Whether this process has already shown ``text`` (a front end's second mirror of it,
    e.g. the report's own warnings, stays silent)."""
    return any(t == text for _, t in _WARNED)


def load_policy(model: Path, cfg: ExoConfig) -> tuple[NumpyPolicy, dict]:
    """The model folder's network as a :class:`NumpyPolicy` and its ``model.json``, checked
    against the config's input set (one line naming the folder otherwise).  A model
    trained for another plant (``model.json``'s ``plant``: body model, exoskeleton, straps,
    expert) is used with a :class:`PlantMismatch` warning naming what differs."""
    model = Path(model)
    meta = read_meta(model)
    text = plant_warning(model, cfg, meta)
    if text is not None and (str(model), text) not in _WARNED:
        _WARNED.add((str(model), text))  # once per process (the registry resets)
        warnings.warn(PlantMismatch(text), stacklevel=2)
    if meta.get("input_set") != cfg.dnn.inputs:
        raise ExoError(f"{model}: model was trained on input set {meta.get('input_set')!r} but "
                       f"dnn.inputs is {cfg.dnn.inputs!r} (set dnn.inputs to match, or retrain)",
                       hint=Hint("train", instead="model"))
    net, _ = load_model(model)  # loads the weights once and checks them against model.json
    return NumpyPolicy({k: v.detach().numpy() for k, v in net.state_dict().items()}, meta), meta
