"""Figures of merit of one closed-loop run against the human alone (SPEC §8)."""

from __future__ import annotations

import numpy as np

from exo.simulator import RunResult


def rms(x: np.ndarray, axis: int = 0) -> np.ndarray:
    """Root mean square along ``axis``."""
    return np.sqrt(np.mean(np.square(x), axis=axis))


def run_metrics(run: RunResult, alone: RunResult) -> dict:
    """Per joint: RMS(T_int − T_intd), RMS T_intd, their ratio, the human's RMS torque with
    the robot and alone (over the same steps) and its reduction in %; the controller's
    step time (median, p95, µs); a hybrid's DNN/P/I RMS parts; the NMPC's solver figures."""
    s = run.series
    n = run.n_steps
    out: dict = {"controller": run.controller, "outcome": run.outcome, "reason": run.reason,
                 "steps": n, "wall_time_s": run.wall_time}
    if "guard_fires" in run.meta:  # steps the runtime guard handed to its fallback
        out["guard_fires"] = run.meta["guard_fires"]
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
    out["human_rms_torque"] = rms(s["T_H"]).tolist()
    out["human_torque_reduction_pct"] = (100 * (1 - rms(s["T_H"]) / base)).tolist()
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
