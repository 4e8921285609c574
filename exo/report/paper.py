"""The paper's numbers (Section 4) and the goals' thresholds, the one place they are typed."""

PAPER = {"train_mse_pct": 0.070, "reduction_pct": (30.9, 41.8, 29.7), "nmpc_ms": 60.0,
         "hybrid_ms": 0.04, "compute_reduction_pct": 99.93}
"""Train MSE (%), human RMS torque reduction per joint (%), NMPC and hybrid step (ms), compute
reduction hybrid vs NMPC (%)."""
GOALS = {"hybrid_vs_dnn": 0.3, "hybrid_vs_nmpc": 1.0, "hybrid_step_us": 5.0,
         "reversing_moves_pct": 1.0, "power_above_5hz_pct": 2.0}
"""The goals' thresholds: hybrid error ≤ this × NMPC-DNN's and × NMPC's, step time (µs);
every controller's T_R: moves reversing with |Δu| > 1 N·m and power above 5 Hz (%)."""
