"""The trained controller as ONNX graphs (``exo export --format onnx``) and their replay in
onnxruntime.  ONNX takes a graph, not C, so Eq. 10 is written here a second time as tensor
operations; the tests hold it to the exported C (policy.c's)."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from exo.config.names import INPUT_SETS
from exo.core.errors import ExoError
from exo.export.export_check import move_bounded, recorded_inputs
from exo.hybrid.pi import pi_parameters
from exo.native.layout import PI_PAR
from exo.net.policy import NumpyPolicy
from exo.pipeline.load import ExoConfig

ONNX_OPSET = 17


def torch_modules(policy: NumpyPolicy, meta: dict, cfg: ExoConfig, precision: str):
    """The folded network and one hybrid step as torch modules in the export's precision
    (the graphs ONNX gets): ``net(x) -> O`` and ``step(x, s, prev) -> (T_R, s⁺, prev⁺)``.
    ``Step`` writes Eq. 10 a second time, as tensor operations (ONNX takes a graph, not
    C); the tests hold it to the exported C, which is policy.c's."""
    import torch  # optional and heavy: only the ONNX export needs it
    from torch import nn  # (the same)

    dt = torch.float32 if precision == "float32" else torch.float64
    fields = INPUT_SETS[meta["input_set"]]
    i_tint, i_tintd = 3 * fields.index("T_int"), 3 * fields.index("T_intd")
    par = PI_PAR.views(pi_parameters(cfg.hybrid, tuple(cfg.straps.lever_arm), cfg.evaluation.control_step))
    rate = cfg.hybrid.rate_limit if cfg.hybrid.rate_limit is not None else float("inf")
    big = 1e30  # stands for inf in the graph (ONNX Clip takes finite bounds)

    def fin(v):
        return float(v) if np.isfinite(v) else big

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            mods = []
            for i, (W, b) in enumerate(policy.layers):
                lin = nn.Linear(W.shape[1], W.shape[0]).to(dt)
                with torch.no_grad():
                    lin.weight.copy_(torch.as_tensor(W, dtype=dt))
                    lin.bias.copy_(torch.as_tensor(b, dtype=dt))
                mods.append(lin)
                if i < len(policy.layers) - 1:
                    mods.append(nn.Tanh())
            self.f = nn.Sequential(*mods)

        def forward(self, x):
            return self.f(x)

    class Step(nn.Module):
        def __init__(self):
            super().__init__()
            self.net = Net()
            self.register_buffer("lever", torch.as_tensor(par["lever"], dtype=dt))
            self.kp, self.ki = float(par["kp"][0]), float(par["ki"][0])
            self.ilim, self.ulim = fin(par["integral_limit"][0]), fin(par["output_limit"][0])
            self.aw, self.rate = bool(par["anti_windup"][0]), fin(rate)

        def forward(self, x, s, prev):
            O = self.net(x)
            e = (x[:, i_tint:i_tint + 3] - x[:, i_tintd:i_tintd + 3]) / self.lever
            s_try = s + e
            s_new = s_try
            if self.aw:
                unsat = O + self.kp * e + self.ki * s_try
                pushing = (torch.abs(unsat) > self.ulim) & (e * unsat > 0)
                s_new = torch.where(pushing, s, s_try)
            if self.ki > 0:
                bound = self.ilim / self.ki
                s_new = torch.clamp(s_new, -bound, bound)
            T = torch.clamp(O + self.kp * e + self.ki * s_new, -self.ulim, self.ulim)
            T = torch.minimum(torch.maximum(T, prev - self.rate), prev + self.rate)
            return T, s_new, T

    return Net().eval(), Step().eval(), dt


def export_onnx(folder: Path, policy: NumpyPolicy, meta: dict, cfg: ExoConfig,
                precision: str) -> dict:
    """``policy.onnx`` (x → O, scaling folded in) and ``hybrid_step.onnx`` (x, s, prev →
    T_R, s⁺, prev⁺: ONNX is stateless, so the integral and the last output are explicit
    inputs and outputs), both checked by ``onnx.checker``."""
    try:  # optional and heavy: the [export] extra
        import onnx
        import torch
    except ImportError:
        raise ExoError("format: onnx needs the onnx package: pip install 'exo[export]'",
                       argument="format") from None
    net, step, dt = torch_modules(policy, meta, cfg, precision)
    n_in = len(meta["inputs"])
    x = torch.zeros(1, n_in, dtype=dt)
    z = torch.zeros(1, 3, dtype=dt)
    batch = {"x": {0: "batch"}, "s": {0: "batch"}, "prev": {0: "batch"}}
    # the TorchScript exporter is deprecated in favour of torch.export, which needs
    # onnxscript; these graphs are plain MLP + elementwise ops, which it handles exactly
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(net, (x,), str(folder / "policy.onnx"), dynamo=False,
                          opset_version=ONNX_OPSET, input_names=["x"], output_names=["O"],
                          dynamic_axes={"x": {0: "batch"}, "O": {0: "batch"}})
        torch.onnx.export(step, (x, z, z), str(folder / "hybrid_step.onnx"), dynamo=False,
                          opset_version=ONNX_OPSET, input_names=["x", "s", "prev"],
                          output_names=["T_R", "s_next", "prev_next"], dynamic_axes=batch)
    for name in ("policy.onnx", "hybrid_step.onnx"):
        onnx.checker.check_model(onnx.load(str(folder / name)))
    return {"onnx_opset": ONNX_OPSET, "onnx_files": ["policy.onnx", "hybrid_step.onnx"]}


def replay_onnx(folder: Path, results: Path, policy: NumpyPolicy, meta: dict, cfg: ExoConfig,
                precision: str) -> dict:
    """The recorded unseen case through onnxruntime: max |ΔT_R| against torch (the same
    graph in the same precision) and against the evaluated controller."""
    try:  # optional and heavy: the [export] extra
        import onnxruntime as ort
        import torch
    except ImportError:
        raise ExoError("verify: the ONNX export's replay needs onnxruntime: pip install "
                       "'exo[export]'", argument="verify") from None
    net, step, dt = torch_modules(policy, meta, cfg, precision)
    npdt = np.float32 if precision == "float32" else np.float64
    fields = INPUT_SETS[meta["input_set"]]
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    out = {}
    for name, graph in (("nmpc-dnn", "policy.onnx"), ("hybrid", "hybrid_step.onnx")):
        sess = ort.InferenceSession(str(folder / graph), opts, providers=["CPUExecutionProvider"])
        X, g = recorded_inputs(results, name, fields, npdt)
        if name == "nmpc-dnn":
            got = sess.run(["O"], {"x": X})[0]
            with torch.no_grad():
                ref = net(torch.as_tensor(X)).numpy()
        else:
            s, p = np.zeros((1, 3), npdt), np.zeros((1, 3), npdt)
            ts, tp = torch.zeros(1, 3, dtype=dt), torch.zeros(1, 3, dtype=dt)
            got, ref = np.zeros((len(X), 3)), np.zeros((len(X), 3))
            with torch.no_grad():
                for k in range(len(X)):
                    T, s, p = sess.run(None, {"x": X[k:k + 1], "s": s, "prev": p})
                    got[k] = T[0]
                    Tt, ts, tp = step(torch.as_tensor(X[k:k + 1]), ts, tp)
                    ref[k] = Tt.numpy()[0]
        evaluated = move_bounded(got, cfg.hybrid.rate_limit) if name == "nmpc-dnn" else got
        out[name] = {"steps": len(X), "max_abs_diff_vs_torch_Nm": float(np.max(np.abs(got - ref))),
                     "max_abs_diff_vs_evaluated_Nm": float(np.max(np.abs(evaluated - g["T_R"])))}
    return out
