"""`exo export`: the exported C99 controller against the evaluated one."""

from __future__ import annotations

import ctypes
import json
import re
import shutil
import subprocess

import numpy as np
import pytest
import torch
from conftest import SMOKE, run_exo

from exo.core.errors import ExoError
from exo.export import c_export, export_check, onnx_export
from exo.hybrid.learned import HybridController
from exo.native.cbuild import find_compiler
from exo.net.policy import load_policy
from exo.pipeline.load import load_config
from exo.sim.protocol import Observation
from stages import export

needs_cc = pytest.mark.skipif(find_compiler() is None, reason="no C compiler (gcc) on this machine")


@needs_cc
@pytest.mark.parametrize("precision,tol", [("float32", 1e-4), ("float64", 0.0)])
def test_replay_matches_the_evaluated_controller(pipeline, tmp_path, precision, tol):
    """Every step of the unseen case, fed the recorded observations: float64 reproduces
    the evaluated C policy bit for bit (the export is policy.c's shared part, the same
    double operations in the same order), float32 to its 7 digits on torques of ~100 N·m
    (1e-4 N·m)."""
    cfg = load_config(SMOKE)
    _, m = export.run(cfg, model=pipeline["model"], precision=precision, verify=True,
                      results=pipeline["evaluate"] / "results.h5", out=tmp_path / "exp")
    for name in ("hybrid", "nmpc-dnn"):
        r = m["verify"]["replay"][name]
        assert r["steps"] > 100 and r["max_abs_diff_Nm"] <= tol, (name, r)
    assert m["verify"]["hybrid_step_ns"] > 0
    # the example compiles and runs against the header alone
    exe = tmp_path / "example"
    subprocess.run([find_compiler(), "-std=c99", "-Wall", "-Werror", "-o", str(exe),
                    str(tmp_path / "exp" / "example.c"), str(tmp_path / "exp" / "exo_hybrid.c"),
                    "-lm"], check=True)
    assert "T_R =" in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout


def test_header_documents_inputs_and_envelope_from_model_json(pipeline):
    cfg = load_config(SMOKE)
    policy, meta = load_policy(pipeline["model"], cfg)
    header, _, _ = c_export.render(policy, meta, cfg, "abc", "float32")
    rows = re.findall(r"x\[\s*(\d+)\]\s+(\S+)\s.*training range \[(\S+), (\S+)\]", header)
    assert [r[1] for r in rows] == meta["inputs"]  # order and names as in model.json
    lo, hi = meta["input_scaler"]["lo"], meta["input_scaler"]["hi"]
    for (_, _, a, b), x, y in zip(rows, lo, hi, strict=True):
        assert float(a) == pytest.approx(x, rel=1e-5) and float(b) == pytest.approx(y, rel=1e-5)
    assert "#define EXO_N_IN 12" in header and 'EXO_MODEL_HASH "abc"' in header
    sizes = c_export.sizes(policy, "float32")
    assert sizes["multiply_adds_per_step"] == 12 * 50 + 50 * 50 * 2 + 50 * 3
    assert sizes["flash_bytes_weights"] == 4 * sizes["parameters"] <= 24 * 1024


def test_export_refuses_a_model_whose_files_disagree(pipeline, tmp_path):
    bad = tmp_path / "model"
    shutil.copytree(pipeline["model"], bad)
    meta = json.loads((bad / "model.json").read_text())
    meta["inputs"] = meta["inputs"] + ["T_R_prev[ankle]", "T_R_prev[knee]", "T_R_prev[hip]"]
    meta["input_set"] = "paper+prev"
    for side in ("lo", "hi"):
        meta["input_scaler"][side] += [0.0, 0.0, 0.0] if side == "lo" else [1.0, 1.0, 1.0]
    (bad / "model.json").write_text(json.dumps(meta))
    cfg = load_config(SMOKE, ["dnn.inputs=paper+prev"])
    with pytest.raises(ExoError, match="disagree"):
        export.run(cfg, model=bad, out=tmp_path / "exp")
    p = run_exo("export", "--config", SMOKE, "--set", "dnn.inputs=paper+prev", "--model", bad,
                "--out", tmp_path / "exp2", env=pipeline["env"])
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error:")]
    assert p.returncode == 2 and len(errors) == 1 and "disagree" in errors[0], p.stderr


@needs_cc
def test_anti_windup_and_saturation_match_the_python_controller(pipeline, tmp_path):
    """A constant force error the saturated output cannot remove, 400 steps, with the move
    bound on (it binds on the first steps): the exported C (float64) and the evaluated
    controller give the same T_R at every step."""
    cfg = load_config(SMOKE, ["hybrid.anti_windup=true", "hybrid.integral_limit=15",
                              "hybrid.output_limit=20", "hybrid.rate_limit=3"])
    policy, meta = load_policy(pipeline["model"], cfg)
    folder, _ = export.run(cfg, model=pipeline["model"], precision="float64", out=tmp_path / "e")
    lib_path = tmp_path / "lib.so"
    export_check.compile_shared(folder, lib_path)
    lib = ctypes.CDLL(str(lib_path))
    lever = cfg.straps.lever_arm
    obs = Observation.make(0.0, np.radians([70, 60, -80]), np.zeros(3), np.array([30.0, 80, -60]),
                           np.array([0.0, 60, -90]), np.zeros(3), lever)
    ref = HybridController(policy, meta["input_set"], cfg.hybrid, lever)
    ref.reset(None)
    state = (ctypes.c_double * c_export.STATE_WORDS)()
    lib.exo_hybrid_init(state)
    x = np.ascontiguousarray(obs.vector[:12])
    y = np.zeros(3)
    saturated = 0
    for _ in range(400):
        want = ref.step(obs)
        lib.exo_hybrid_step(state, x.ctypes.data_as(ctypes.c_void_p), y.ctypes.data_as(ctypes.c_void_p))
        np.testing.assert_allclose(y, want, rtol=0, atol=1e-12)
        saturated += int(np.any(np.abs(y) >= 20.0 - 1e-12))
    assert saturated > 300  # the trace really saturates
    np.testing.assert_allclose(np.array(state[:3]), ref.integral_sum, atol=1e-12)


@needs_cc
def test_the_onnx_step_in_torch_is_the_exported_c_step(pipeline, tmp_path):
    """The ONNX graph's source (the torch Step, a second writing of Eq. 10 kept because
    ONNX needs a graph) against the exported C, float64, on random inputs around the
    training envelope with anti-windup, the integral clamp, saturation and the move bound
    all acting.  torch sums the network's dot products in another order than the C: a few
    1e-14 N·m on torques of ~100 N·m, so 1e-9 N·m; a different law would show by > 0.1 N·m."""
    cfg = load_config(SMOKE, ["hybrid.anti_windup=true", "hybrid.integral_limit=15",
                              "hybrid.output_limit=20", "hybrid.rate_limit=3"])
    policy, meta = load_policy(pipeline["model"], cfg)
    folder, _ = export.run(cfg, model=pipeline["model"], precision="float64", out=tmp_path / "e")
    export_check.compile_shared(folder, tmp_path / "lib.so")
    lib = ctypes.CDLL(str(tmp_path / "lib.so"))
    _, step, _ = onnx_export.torch_modules(policy, meta, cfg, "float64")
    state = (ctypes.c_double * c_export.STATE_WORDS)()
    lib.exo_hybrid_init(state)
    ts, tp = torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64)
    lo, hi = (np.asarray(meta["input_scaler"][k]) for k in ("lo", "hi"))
    rng = np.random.default_rng(5)
    y, prev = np.zeros(3), np.zeros(3)
    saturated = bounded = clamped = 0
    for k in range(600):
        x = np.ascontiguousarray(lo + (hi - lo) * rng.uniform(-0.1, 1.1, len(lo)))
        if k % 200 < 100:  # a steady push: windup, saturation
            x[6:9] = x[9:12] + 40.0
        lib.exo_hybrid_step(state, x.ctypes.data_as(ctypes.c_void_p), y.ctypes.data_as(ctypes.c_void_p))
        with torch.no_grad():
            T, ts, tp = step(torch.as_tensor(x[None]), ts, tp)
        np.testing.assert_allclose(y, T[0].numpy(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.array(state[:3]), ts[0].numpy(), rtol=0, atol=1e-9)
        saturated += int(np.sum(np.abs(y) >= 20.0 - 1e-12))
        clamped += int(np.sum(np.abs(cfg.hybrid.ki * np.array(state[:3])) >= 15.0 - 1e-9))
        bounded += int(np.sum(np.abs(y - prev) >= 3.0 - 1e-12))
        prev = y.copy()
    # of 1800 joint-steps, measured 1125 / 1232 / 783; 100 shows each was exercised
    assert saturated > 100 and clamped > 100 and bounded > 100, (saturated, clamped, bounded)


@pytest.mark.parametrize("precision,tol", [("float32", 1e-4), ("float64", 1e-9)])
def test_onnx_graphs_run_in_onnxruntime_like_torch(pipeline, tmp_path, precision, tol):
    """policy.onnx and the stateless hybrid_step.onnx pass onnx.checker and, run by
    onnxruntime over the recorded unseen case, agree with the same graph in torch and with
    the evaluated controller: to rounding in float64; in float32 to a few ULPs of torques
    of ~150 N·m (ULP 1.5e-5 N·m there), hence 1e-4."""
    pytest.importorskip("onnxruntime")
    cfg = load_config(SMOKE)
    folder, m = export.run(cfg, model=pipeline["model"], precision=precision, verify=True,
                           results=pipeline["evaluate"] / "results.h5", out=tmp_path / "o",
                           fmt="onnx")
    assert (folder / "policy.onnx").is_file() and (folder / "hybrid_step.onnx").is_file()
    assert m["onnx_opset"] == onnx_export.ONNX_OPSET
    for name in ("nmpc-dnn", "hybrid"):
        r = m["verify"]["onnx"][name]
        assert r["max_abs_diff_vs_torch_Nm"] <= tol and r["max_abs_diff_vs_evaluated_Nm"] <= tol, r


@needs_cc
def test_the_float32_exports_tanh_against_the_float64_one(tmp_path):
    """The float32 export's tanh (a rational function, no exp) built as the export builds
    it (gcc -O2, float), against numpy's float64 tanh on 400,001 points of [-12, 12] and on
    tiny arguments: relative error ≤ 4e-7 (the fit's 1.25e-7 plus a few float32 roundings,
    eps 1.19e-7; measured 3.1e-7), exactly ±1 past ±9, NaN to -1 like the exp form."""
    from exo.net.policy import shared_c_source

    src = tmp_path / "t.c"
    src.write_text("#include <math.h>\ntypedef float exo_real;\n#define EXO_SHARED static\n"
                   "#define EXO_EXP expf\n#define EXO_FABS fabsf\n"
                   "#define EXO_TANH exo_tanh_rational\n#include \"exo_dims.h\"\n"
                   + shared_c_source()
                   + "void tanh_all(const float *x, float *y, int n) {\n"
                     "    for (int i = 0; i < n; ++i) y[i] = exo_tanh_rational(x[i]);\n}\n")
    from exo.native.layout import HYBRID_OUT, OBS, PI_PAR, c_header

    (tmp_path / "exo_dims.h").write_text(c_header(OBS, PI_PAR, HYBRID_OUT))
    lib = tmp_path / "t.so"
    subprocess.run([find_compiler(), "-std=c99", "-O2", "-fPIC", "-shared", "-Wall", "-Werror",
                    "-Wno-unused-function", "-o", str(lib), str(src), "-lm"], check=True)
    fn = ctypes.CDLL(str(lib)).tanh_all
    x = np.concatenate([np.linspace(-12, 12, 400_001), np.geomspace(1e-30, 1e-2, 500),
                        [np.nan, 9.0, 50.0, -50.0]]).astype(np.float32)
    y = np.empty_like(x)
    fn(x.ctypes.data_as(ctypes.c_void_p), y.ctypes.data_as(ctypes.c_void_p), ctypes.c_int(len(x)))
    exact = np.tanh(x[:-4].astype(np.float64))
    rel = np.abs(y[:-4] - exact) / np.maximum(np.abs(exact), 1e-300)
    assert rel.max() <= 4e-7, rel.max()
    assert y[-4] == -1.0 and abs(y[-3] - np.tanh(9.0)) < 1e-7 and y[-2] == 1.0 and y[-1] == -1.0


@pytest.mark.parametrize("args, first", [
    (["--format", "xml"], "error: --format: must be c, onnx or all (got 'xml')"),
    (["--precision", "float16"], "error: --precision: must be float32 or float64 (got 'float16')"),
    (["--format", "onnx", "--with-server"], "error: --with-server: the server is C"),
])
def test_bad_export_options_are_named_before_the_model_is_looked_up(tmp_path, args, first):
    """In an empty store (no model anywhere) a bad option of the export's own is still the
    one line the user sees: it is checked before the model is looked for."""
    p = run_exo("export", "--config", SMOKE, *args, root=tmp_path / "empty")
    assert p.returncode == 2
    assert p.stderr.strip().splitlines()[0].startswith(first), p.stderr
    assert not (tmp_path / "empty").exists() or not any((tmp_path / "empty").rglob("*.h"))
