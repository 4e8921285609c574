"""The expert at every control step, offset-free NMPC and the smoothness figures."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from exo.core.errors import ExoError
from exo.evaluate.stability import loop_warnings
from exo.hybrid.expert import NmpcController
from exo.pipeline.load import load_config
from exo.sim.case import make_case
from exo.sim.metrics import high_frequency_share, reversal_share
from exo.sim.simulator import load_case_constants, simulate

# the paper's gains read literally: the same C1, C2 and r2 at every control step
PAPER_PER_STEP = ["nmpc.reference_step=null", "nmpc.c1=[0.05, 0.05, 0.1]",
                  "nmpc.c2=[0.01, 0.01, 0.03]", "nmpc.disturbance_observer=null"]


def test_smoothness_figures_of_closed_form_signals():
    t = np.arange(0, 2.0, 0.002)[:, None]
    # ±2 N·m alternating: every move reverses and is 4 N·m
    alt = np.where(np.arange(len(t)) % 2 == 0, 2.0, -2.0)[:, None] * np.ones((1, 3))
    assert reversal_share(alt) == pytest.approx([100.0] * 3)
    # a 1 Hz squat-like torque of 50 N·m: moves are 0.63 N·m at most, none reverses > 1
    slow = 50 * np.sin(2 * np.pi * t) * np.ones((1, 3))
    assert np.all(reversal_share(slow) == 0)
    # a pure 1 Hz sine has no power above 5 Hz, a 10 Hz one all of it, and 1 Hz + 10 Hz of
    # equal amplitude half of it (the Hann window's leakage between the two: < 1e-5 %)
    assert np.allclose(high_frequency_share(slow, 0.002), 0.0, atol=1e-6)
    fast = np.sin(2 * np.pi * 10 * t) * np.ones((1, 3))
    assert np.allclose(high_frequency_share(fast, 0.002), 100.0, atol=1e-6)
    assert np.allclose(high_frequency_share(slow / 50 + fast, 0.002), 50.0, atol=1e-3)
    # a ramp (a run ending at another torque than it began) is slow, not ringing: the
    # window keeps its end-to-end jump out of the high bins (unwindowed: 5.8 %)
    assert np.all(high_frequency_share(t * np.ones((1, 3)), 0.002) < 1e-2)
    # the Nyquist bin counts once: 1 Hz of amplitude 1 plus ±0.3 alternating is
    # 0.09 / (0.5 + 0.09) = 15.3 % of the power above 5 Hz (to the window's 0.1 %)
    mixed = np.sin(2 * np.pi * t) + np.where(np.arange(len(t)) % 2 == 0, 0.3, -0.3)[:, None]
    assert abs(high_frequency_share(mixed, 0.002)[0] - 100 * 0.09 / 0.59) < 0.1


def _squat(cfg, h, **kw):
    case = make_case(cfg, mass=kw.get("mass", 75.0), height=kw.get("height", 1.70),
                     cycle_time=kw.get("cycle_time", 3.0), trajectory=kw.get("trajectory", 0),
                     control_step=h)
    run = simulate(case, NmpcController.from_config(cfg))
    s = run.series
    rel = np.sqrt(np.mean((s["T_int"] - s["T_intd"]) ** 2, 0)) / np.sqrt(np.mean(s["T_intd"] ** 2, 0))
    return run.outcome, rel, reversal_share(s["T_R"])


@pytest.mark.parametrize("h", [0.002, 0.004, 0.008])
def test_the_expert_neither_chatters_nor_leaves_its_bounds_at_any_step(paper_cfg, h):
    """The paper config's squat at 2, 4 and 8 ms: within the population's error bounds and
    at most 1 % reversing moves at every joint."""
    outcome, rel, rev = _squat(paper_cfg, h)
    assert outcome == "ok"
    assert np.all(rel <= np.asarray(paper_cfg.evaluation.population.error_bounds)), rel
    assert np.all(rev <= 1.0), rev


def test_the_paper_gains_per_step_chatter_at_4_ms_and_the_check_says_so(paper_cfg):
    """The same squat with the paper's gains read per step is in the Nyquist limit cycle
    at 4 ms (the failure the step-scaled law removes), and the pre-run check flags it
    while it stays silent on the defaults."""
    literal = load_config("configs/paper.yaml", PAPER_PER_STEP)
    _, _, rev = _squat(literal, 0.004)
    assert rev.max() > 10.0, rev
    lines = loop_warnings(literal, [(75.0, 1.70, 0.004)])
    assert len(lines) == 1 and "chatters" in lines[0] and "4 ms" in lines[0], lines
    # at 2 ms too (a third to two thirds of the paper dataset's runs per body chattered), where
    # the loop linearised at standing is stable: only the probe squats see it
    lines = loop_warnings(literal, [(75.0, 1.70, 0.002)])
    assert len(lines) == 1 and "chatters" in lines[0] and "2 ms" in lines[0], lines
    assert loop_warnings(paper_cfg, [(75.0, 1.70, h) for h in (0.002, 0.004, 0.008)]
                         + [(60.0, 1.55, h) for h in (0.002, 0.004, 0.008)]) == []


def test_observer_off_is_the_paper_nmpc():
    """With the observer off and the paper's per-step gains the solver's T_R is the one
    this code produced before the observer and the step law existed (fingerprint recorded
    from that version on this case: 75 kg / 1.70 m, 1.5 s squat, trajectory 3, 4 ms,
    disturbance on).  Bit for bit on the recording machine; an AVX2-only machine (numpy's
    SIMD target X86_V3) gives 4.0133127337 at step 100 (2e-8 relative), so the check is
    1e-7 relative: far below what a change of the solver or its gains moves (1e-3)."""
    cfg = load_config("configs/paper.yaml", PAPER_PER_STEP)
    case = make_case(cfg, mass=75.0, height=1.7, cycle_time=1.5, trajectory=3,
                     control_step=0.004, disturbance=True)
    ctl = NmpcController.from_config(cfg)
    if ctl.kernels.mode != "compiled":
        pytest.skip("the fingerprint is the compiled solver's")
    u = np.ascontiguousarray(simulate(case, ctl).series["T_R"])
    assert u.shape == (375, 3)
    recorded = [4.0133126571302125, -48.85148970084357, 79.47584557385443]
    np.testing.assert_allclose(u[100], recorded, rtol=1e-7)


def _standing_under_constant_disturbance(cfg, seconds: float) -> np.ndarray:
    """T_int − T_intd per step of the NMPC loop holding the standing posture while a
    constant torque (the config's disturbance) acts on every robot joint."""
    h = 0.002
    case = make_case(cfg, mass=75.0, height=1.70, cycle_time=1.0, trajectory=0,
                     control_step=h, disturbance=True)
    ctl = NmpcController.from_config(cfg)
    k = ctl.kernels
    th0, _, _ = case.trajectory.evaluate(np.array([0.0]))
    q0 = th0[0]
    ps, ob = k.plant_step, k.observe
    load_case_constants(k, case, disturbance=True)
    a, res = ps.arg, ps.res
    a["ref"][:] = np.tile(np.concatenate([q0, np.zeros(6)]), len(a["ref"]) // 9)
    a["xh"][:] = a["xr"][:] = np.concatenate([q0, np.zeros(3)])
    a["tfelt"][:] = 0.0
    ctl.reset(case)
    from exo.sim.protocol import Observation

    u = np.zeros(3)
    errs = []
    for i in range(round(seconds / h)):
        ob.arg["xh"][:], ob.arg["xr"][:] = a["xh"], a["xr"]
        ob()
        tint, tintd = ob.res["T_int"].copy(), ob.res["T_intd"].copy()
        errs.append(tint - tintd)
        obs = Observation.make(i * h, a["xr"][0:3], a["xr"][3:6], tint, tintd, u, case.lever_arm)
        u = np.array(ctl.step(obs), float)
        a["u"][:] = u
        for c in range(case.plant_calls):
            a["t0"][:] = i * h + c * h / case.plant_calls
            ps()
            a["xh"][:], a["xr"][:], a["tfelt"][:] = res["xh_next"], res["xr_next"], res["tfelt_next"]
    return np.array(errs)


def test_offset_free_nmpc_removes_the_steady_error_of_a_constant_disturbance():
    """A constant 10 N·m on every robot joint while standing: the plain NMPC settles with
    an offset in T_int − T_intd, the offset-free one drives it to zero.  Bound: the
    loop's slowest mode at standing decays at ≈ 2.4 /s (exo.evaluate.stability, this body), so
    after 4 s what is left of the initial error is e^(−9.6) ≈ 7e-5 of it; 1 % of the plain
    offset leaves room for the observer's own 32 ms time constant and the settling."""
    dist = ["disturbance.terms=[{amplitude: 10.0, frequency: 0.0, phase: 1.5707963267948966}]"]
    plain = load_config("configs/paper.yaml", [*dist, "nmpc.disturbance_observer=null"])
    free = load_config("configs/paper.yaml", [*dist, "nmpc.disturbance_observer={bandwidth_hz: 5}"])
    e_plain = _standing_under_constant_disturbance(plain, 4.0)
    e_free = _standing_under_constant_disturbance(free, 4.0)
    offset = np.abs(e_plain[-50:].mean(axis=0))
    assert offset.max() > 0.5, offset  # the plain NMPC has an offset worth removing
    assert np.all(np.abs(e_plain[-50:] - e_plain[-1]) < 0.05 * offset.max())  # settled
    assert np.all(np.abs(e_free[-1]) <= 0.01 * offset.max()), (e_free[-1], offset)


def test_an_undetectable_observer_is_refused_in_one_line(tmp_path):
    bad = "nmpc.disturbance_observer={outputs: [ankle_velocity, knee_velocity]}"
    cfg = load_config("configs/paper.yaml", [bad])
    case = make_case(cfg, mass=75.0, height=1.7, cycle_time=1.0, trajectory=0, control_step=0.002)
    with pytest.raises(ExoError, match="not detectable") as err:
        NmpcController.from_config(cfg).reset(case)  # before the run's first step
    assert "hip" in str(err.value) and "\n" not in str(err.value)
    # the hip seen through its angle alone is enough: detectable
    NmpcController.from_config(load_config("configs/paper.yaml", [
        "nmpc.disturbance_observer={outputs: [ankle_velocity, knee_velocity, hip_angle]}"])).reset(case)
    p = subprocess.run([sys.executable, "-m", "exo_cli", "simulate", "--set", bad],
                       capture_output=True, text=True, env={"EXO_ARTIFACTS": str(tmp_path),
                                                             "PATH": "/usr/bin:/bin"})
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode != 0 and len(lines) == 1 and "not detectable" in lines[0], p.stderr
    assert not any(tmp_path.glob("simulate/*"))  # refused before any work


def test_the_pi_integral_has_one_gain_per_second_at_every_step():
    """K_I weights the sum of F_int − F_intd per step: at 4 and 8 ms the weight is 2 and 4 ×
    the 2 ms one (the same integral per second); hybrid.reference_step = null is Eq. 10 as
    written, K_I per step at every step."""
    from exo.config.schema import Hybrid
    from exo.hybrid.pi import pi_parameters
    from exo.native.layout import PI_PAR

    g = Hybrid(kp=0.2, ki=0.13)
    ki = [PI_PAR.view(pi_parameters(g, (0.5, 0.4, 0.4), h), "ki")[0] for h in (0.002, 0.004, 0.008)]
    assert ki == [0.13, 0.26, 0.52]
    literal = Hybrid(kp=0.2, ki=0.13, reference_step=None)
    assert PI_PAR.view(pi_parameters(literal, (0.5, 0.4, 0.4), 0.008), "ki")[0] == 0.13
