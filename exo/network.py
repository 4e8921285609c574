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

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from exo.errors import ExoError

INPUT_SETS: dict[str, tuple[str, ...]] = {
    "paper": ("theta_r", "dtheta_r", "T_int", "T_intd"),
    "paper+prev": ("theta_r", "dtheta_r", "T_int", "T_intd", "T_R_prev"),
}
OUTPUT_FIELDS = ("T_R",)
JOINT_SUFFIX = ("ankle", "knee", "hip")


def column_names(fields: tuple[str, ...]) -> list[str]:
    return [f"{f}[{j}]" for f in fields for j in JOINT_SUFFIX]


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
        span = np.where(hi - lo > 1e-12, hi - lo, 1.0)  # a constant column maps to −1
        return cls(lo.astype(np.float64), (lo + span).astype(np.float64))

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
    import torch.nn as nn

    layers: list = []
    width = n_in
    for h in hidden:
        layers += [nn.Linear(width, h), nn.Tanh()]
        width = h
    layers.append(nn.Linear(width, n_out))
    return nn.Sequential(*layers)


def save_model(folder: Path, model, meta: dict) -> None:
    import torch

    folder.mkdir(parents=True, exist_ok=True)
    torch.save({k: v.detach().cpu() for k, v in model.state_dict().items()}, folder / "model.pt")
    (folder / "model.json").write_text(json.dumps(meta, indent=2))


def read_meta(folder: Path) -> dict:
    path = Path(folder) / "model.json"
    if not path.is_file():
        raise ExoError(f"{folder}: no model.json (not a model folder from `exo train`)")
    return json.loads(path.read_text())


def load_model(folder: Path):
    """``(torch model, meta)`` from a model folder; the architecture is checked."""
    import torch

    folder = Path(folder)
    meta = read_meta(folder)
    model = build_mlp(len(meta["inputs"]), meta["hidden"], len(meta["outputs"]))
    try:
        state = torch.load(folder / "model.pt", map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ExoError(f"{folder / 'model.pt'}: file not found") from None
    try:
        model.load_state_dict(state)
    except RuntimeError:
        shapes = {k: tuple(v.shape) for k, v in state.items()}
        raise ExoError(f"{folder / 'model.pt'}: weights {shapes} do not match the architecture "
                       f"in model.json (inputs {len(meta['inputs'])}, hidden {meta['hidden']})"
                       ) from None
    model.eval()
    return model, meta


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

    def __call__(self, x: np.ndarray) -> np.ndarray:
        h = np.asarray(x, np.float64)
        for W, b in self.layers[:-1]:
            h = np.tanh(W @ h + b) if h.ndim == 1 else np.tanh(h @ W.T + b)
        W, b = self.layers[-1]
        return W @ h + b if h.ndim == 1 else h @ W.T + b


def policy_expression(layers, x):
    """The folded network as a CasADi expression of ``x`` (SX)."""
    import casadi as ca

    h = x
    for W, b in layers[:-1]:
        h = ca.tanh(ca.mtimes(ca.DM(W), h) + ca.DM(b))
    W, b = layers[-1]
    return ca.mtimes(ca.DM(W), h) + ca.DM(b)


def policy_function(policy: NumpyPolicy):
    """``policy(x) -> T_R`` as a CasADi Function with the folded weights as constants."""
    import casadi as ca

    n_in = policy.layers[0][0].shape[1]
    x = ca.SX.sym("x", n_in)
    return ca.Function("exo_policy", [x], [policy_expression(policy.layers, x)], ["x"], ["T_R"])


class CPolicy:
    """The folded network in hand-written C (``csrc/policy.c``), weights in arrays.

    ``x`` and ``y`` are the input and output buffers: fill ``x``, call, read ``y``.
    ``hybrid_step(par, s, out)`` runs Eq. 10 on the same network (see policy.c)."""

    def __init__(self, policy: NumpyPolicy):
        import ctypes

        from exo.kernels import CSRC, compile_functions
        from exo.layout import HYBRID_OUT, OBS, PI_PAR, c_header

        lib = ctypes.CDLL(str(compile_functions([], "policies", (CSRC / "policy.c",),
                                                c_header(OBS, PI_PAR, HYBRID_OUT))))
        self.sizes = np.array([policy.layers[0][0].shape[1]] + [W.shape[0] for W, _ in policy.layers],
                              np.int32)
        self.params = np.concatenate([np.concatenate([W.ravel(order="C"), b])
                                      for W, b in policy.layers])
        self.work = np.zeros(2 * int(self.sizes.max()))
        self.x = np.zeros(int(self.sizes[0]))
        self.y = np.zeros(int(self.sizes[-1]))
        self.n_layers = len(policy.layers)
        vp = ctypes.c_void_p
        self._eval = lib.exo_mlp_eval
        self._eval.argtypes = [vp, ctypes.c_int, vp, vp, vp, vp]
        self._hyb = lib.exo_hybrid_step
        self._hyb.argtypes = [vp, ctypes.c_int, vp, vp, vp, vp, vp, vp]
        self._p = (self.sizes.ctypes.data, self.params.ctypes.data, self.x.ctypes.data,
                   self.y.ctypes.data, self.work.ctypes.data)

    def __call__(self) -> None:
        sz, pr, x, y, w = self._p
        self._eval(sz, self.n_layers, pr, x, y, w)

    def hybrid_step(self, par_ptr: int, s_ptr: int, out_ptr: int) -> None:
        sz, pr, x, _, w = self._p
        self._hyb(sz, self.n_layers, pr, x, par_ptr, s_ptr, out_ptr, w)


def compiled_policy(policy: NumpyPolicy) -> CPolicy:
    """The policy in C (a fraction of a µs of arithmetic per sample, see ``exo bench``)."""
    return CPolicy(policy)
