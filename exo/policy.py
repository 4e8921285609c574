"""The trained network at inference: numpy, CasADi and hand-written C (no torch).

A model folder from ``exo train`` holds the torch ``state_dict`` and ``model.json``
(:mod:`exo.network`, the training side).  Here its layers are taken out as numpy arrays with
the input and output scalers folded into the first and last layer
(:class:`NumpyPolicy`); the same folded weights drive a CasADi expression
(:func:`policy_expression`, the reference of the C code and the interpreted fallback) and
the C kernels of ``csrc/policy.c`` (:class:`CPolicy`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from exo.config import ExoConfig
from exo.errors import ExoError
from exo.network import Scaler, load_model, read_meta


def model_hash(model: Path) -> str:
    """SHA-256 of a model folder's ``model.json`` and ``model.pt``, truncated."""
    h = hashlib.sha256()
    for name in ("model.json", "model.pt"):
        h.update((Path(model) / name).read_bytes())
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
    ``hybrid_step(par, s, prev, out)`` runs Eq. 10 on the same network, ``limited`` the
    network with the move bound (see policy.c)."""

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
        self._hyb.argtypes = [vp, ctypes.c_int, vp, vp, vp, vp, vp, vp, vp]
        self._lim = lib.exo_mlp_limited
        self._lim.argtypes = [vp, ctypes.c_int, vp, vp, vp, vp, ctypes.c_double, vp]
        self.guard = lib.exo_guard
        self.guard.argtypes = [ctypes.c_int, ctypes.c_int, vp, vp, ctypes.c_double]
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


def load_policy(model: Path, cfg: ExoConfig) -> tuple[NumpyPolicy, dict]:
    """The model folder's network as a :class:`NumpyPolicy` and its ``model.json``, checked
    against the config's input set (one line naming the folder otherwise)."""
    model = Path(model)
    meta = read_meta(model)
    if meta.get("input_set") != cfg.dnn.inputs:
        raise ExoError(f"{model}: model was trained on input set {meta.get('input_set')!r} but "
                       f"dnn.inputs is {cfg.dnn.inputs!r}; retrain or --set dnn.inputs=...")
    net, _ = load_model(model)  # loads the weights once and checks them against model.json
    return NumpyPolicy({k: v.detach().numpy() for k, v in net.state_dict().items()}, meta), meta
