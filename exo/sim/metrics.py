"""Figures of merit of one closed-loop run against the human alone (SPEC §8)."""

from __future__ import annotations

import numpy as np

from exo.sim.simulator import RunResult


def rms(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Root mean square along ``axis``."""
    return np.sqrt(np.mean(np.square(x), axis=axis))


REVERSAL_MOVE = 1.0  # N·m: a move this large that reverses the previous one is chatter
RINGING_HZ = 5.0  # squats live below 2 Hz: T_R's power above this is ringing


def reversal_share(u: np.ndarray) -> np.ndarray:
    """Per joint, the share (%) of the moves ``Δu_k = u_k − u_{k−1}`` that reverse the
    previous move's sign with ``|Δu_k| > 1 N·m``: 0 for a smooth torque, → 100 in the
    move-bound-sized limit cycle at the Nyquist frequency."""
    du = np.diff(np.asarray(u, float), axis=0)
    if len(du) < 2:
        return np.zeros(np.shape(u)[1])
    rev = (du[1:] * du[:-1] < 0) & (np.abs(du[1:]) > REVERSAL_MOVE)
    return 100.0 * rev.mean(axis=0)


def high_frequency_share(u: np.ndarray, step: float, above_hz: float = RINGING_HZ) -> np.ndarray:
    """Per joint, the share (%) of ``u``'s power (its mean removed: a squat's torque is
    mostly a slow offset) at frequencies above ``above_hz``, from the Hann-windowed
    one-sided periodogram of the run sampled every ``step`` seconds (the window keeps a
    run that ends at another torque than it began from leaking into high frequencies;
    interior bins count twice, DC and the Nyquist bin once)."""
    x = np.asarray(u, float)
    n = len(x)
    if n < 4:
        return np.zeros(x.shape[1])
    w = np.hanning(n)[:, None]
    spec = np.abs(np.fft.rfft((x - x.mean(axis=0)) * w, axis=0)) ** 2
    spec[1:(n + 1) // 2] *= 2.0  # one-sided: every bin but DC and (n even) Nyquist twice
    f = np.fft.rfftfreq(n, step)
    total = spec[f > 0].sum(axis=0)
    high = spec[f > above_hz].sum(axis=0)
    return 100.0 * np.divide(high, total, out=np.zeros_like(total), where=total > 0)


def smoothness(u: np.ndarray, step: float) -> dict:
    """The two smoothness figures of a run's ``T_R`` (per joint, %)."""
    return {"reversing_moves_pct": reversal_share(u).tolist(),
            "power_above_5hz_pct": high_frequency_share(u, step).tolist()}


def run_metrics(run: RunResult, alone: RunResult) -> dict:
    """Per joint: RMS(T_int − T_intd), RMS T_intd, their ratio (in a world: against the
    T_intd the controller was asked for, its own human model at the sensed angles; the
    assistance error against the true person's T_intd apart), the human's RMS torque with
    the robot and alone (over the same steps) and its reduction in %; the controller's
    step time (median, p95, µs); a hybrid's DNN/P/I RMS parts; the NMPC's solver figures."""
    s = run.series
    n = run.n_steps
    out: dict = {"controller": run.controller, "outcome": run.outcome, "reason": run.reason,
                 "steps": n, "wall_time_s": run.wall_time}
    if "guard_fires" in run.meta:  # steps the runtime guard handed to its fallback
        out["guard_fires"] = run.meta["guard_fires"]
    if "outside_envelope_pct" in run.meta:  # a learned one's steps beyond its training inputs
        out["outside_envelope_pct"] = run.meta["outside_envelope_pct"]
    if n == 0:
        return out
    base = rms(alone.series["T_H"][:n])
    out["human_rms_torque_alone"] = base.tolist()
    if run.controller == "none":
        out["human_rms_torque"] = base.tolist()
        return out
    err = rms(s["T_int"] - s["T_intd"])
    out["rms_tracking_error"] = err.tolist()
    out["rms_T_intd"] = rms(s["T_intd"]).tolist()
    out["relative_tracking_error"] = (err / rms(s["T_intd"])).tolist()
    if "T_intd_true" in s:  # in a world: what the controller's human model costs, apart
        aerr = rms(s["T_int"] - s["T_intd_true"])
        out["rms_assistance_error"] = aerr.tolist()
        out["relative_assistance_error"] = (aerr / rms(s["T_intd_true"])).tolist()
        # the target itself against the true person's, as torque at the joint: a reading is
        # the true torque over the sensor's scale (its lever-arm factor, a calibration's
        # gains), so the torque the controller is after is that scale × T_intd
        scale = np.asarray(run.meta.get("sensor_scale", np.ones(3)), float)
        terr = rms(scale * s["T_intd"] - s["T_intd_true"])
        out["relative_target_error"] = (terr / rms(s["T_intd_true"])).tolist()
    out["human_rms_torque"] = rms(s["T_H"]).tolist()
    out["human_torque_reduction_pct"] = (100 * (1 - rms(s["T_H"]) / base)).tolist()
    if n > 1 and "T_R" in s:
        out.update(smoothness(s["T_R"], float(s["t"][1] - s["t"][0])))
    out["step_time_median_us"] = float(np.median(s["step_time"]) * 1e6)
    out["step_time_p95_us"] = float(np.percentile(s["step_time"], 95) * 1e6)
    if "O" in s:
        for key, name in (("O", "rms_dnn_part"), ("P", "rms_p_part"), ("I", "rms_i_part")):
            out[name] = rms(s[key]).tolist()
    st = s["solver_time"][np.isfinite(s["solver_time"])]
    if st.size:
        out["solve_time_median_us"] = float(np.median(st) * 1e6)
        out["solve_time_p95_us"] = float(np.percentile(st, 95) * 1e6)
        out["solver_failures"] = int(np.sum(s["solver_status"] != 0))
        out["solver_iterations_mean"] = float(np.mean(s["solver_iterations"]))
    return out
