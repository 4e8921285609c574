"""Relations between config fields, all checked in one place.

Above both the schema and the squat family: a config is consistent only when its
trajectory ranges can draw the family, so :func:`check_consistency` draws it once.
"""

from __future__ import annotations

from exo.config import registry
from exo.config.schema import ExoConfig, Sampling
from exo.core.errors import ConfigError
from exo.motion.trajectories import squat_family


def _sampling_problems(where: str, sa: Sampling) -> list[str]:
    out = []
    for name in ("heights", "bmi", "cycle_times", "disturbance_scales"):
        lo, hi = getattr(sa, name)
        if lo > hi:
            out.append(f"{where}.{name}: lower bound {lo} above upper bound {hi}")
    if not (1.0 < sa.heights[0] and sa.heights[1] <= 2.5):
        out.append(f"{where}.heights: must lie within (1.0, 2.5] m (got {list(sa.heights)})")
    if not (10 < sa.bmi[0] and sa.bmi[1] <= 60):
        out.append(f"{where}.bmi: must lie within (10, 60] kg/m² (got {list(sa.bmi)})")
    if sa.cycle_times[0] <= 0.2:
        out.append(f"{where}.cycle_times: must be above 0.2 s (got {list(sa.cycle_times)})")
    if sa.disturbance_scales[0] < 0:
        out.append(f"{where}.disturbance_scales: must be ≥ 0 (got {list(sa.disturbance_scales)})")
    return out


def rounded(x: float) -> float:
    """A drawn value as a certificate run keeps it: 12 significant digits, so that its
    ``exo simulate`` command, printed in decimal, is exactly the same case."""
    return float(f"{x:.12g}")


def _certify_problems(cfg: ExoConfig) -> list[str]:
    """A certificate's distribution must be one that can be sampled: its corners, rounded
    as the draws are, inside the model's bounds."""
    ce, out = cfg.certify, []
    for name in ("heights", "bmi", "cycle_times", "disturbance_scales", "disturbance_phase"):
        lo, hi = getattr(ce, name)
        if lo > hi:
            out.append(f"certify.{name}: empty range (lower bound {lo} above upper bound {hi})")
    if ce.bodies is None:
        if not (1.0 < rounded(ce.heights[0]) and ce.heights[1] <= 2.5):
            out.append(f"certify.heights: must lie within (1.0, 2.5] m (got {list(ce.heights)})")
        if not (10 < ce.bmi[0] and ce.bmi[1] <= 60):
            out.append(f"certify.bmi: must lie within (10, 60] kg/m² (got {list(ce.bmi)})")
        masses = [rounded(rounded(b) * rounded(h) ** 2) for b in ce.bmi for h in ce.heights]
        if min(masses) <= 20 or max(masses) > 250:
            out.append(f"certify.bmi: with certify.heights gives masses {min(masses):.1f}.."
                       f"{max(masses):.1f} kg, outside the model's (20, 250] kg")
    elif not ce.bodies:
        out.append("certify.bodies: empty table (give at least one body, or null for the ranges)")
    if not (0.2 < rounded(ce.cycle_times[0]) and ce.cycle_times[1] <= 20):
        out.append(f"certify.cycle_times: must lie within (0.2, 20] s (got {list(ce.cycle_times)})")
    if ce.disturbance_scales[0] < 0:
        out.append(f"certify.disturbance_scales: must be ≥ 0 (got {list(ce.disturbance_scales)})")
    tr = cfg.trajectories
    if ce.trajectories is not None and not ce.trajectories:
        out.append("certify.trajectories: empty list (null draws from every held-out one)")
    for tid in ce.trajectories or []:
        if not tr.n_train <= tid < tr.n_train + tr.n_eval:
            out.append(f"certify.trajectories: id {tid} is not a held-out trajectory "
                       f"({tr.n_train}..{tr.n_train + tr.n_eval - 1})")
    return out


def _controller_problems(cfg: ExoConfig) -> list[str]:
    """Each registered controller's own check (:attr:`exo.config.registry.ControllerSpec.check`),
    for those the config may run (the rollouts' expert among them), at every control step
    it names."""
    chosen = cfg.evaluation.controllers
    named = {cfg.simulate.controller, cfg.dagger.controller, cfg.dataset.expert,
             *(registry.names(evaluated=True) if chosen is None else chosen),
             *cfg.evaluation.population.controllers, *cfg.certify.controllers}
    steps = tuple({cfg.evaluation.control_step, *cfg.dataset.control_steps,
                   cfg.simulate.control_step,
                   cfg.certify.control_step or cfg.evaluation.control_step})
    out = []
    for name, spec in registry.controllers().items():
        if name in named and spec.check is not None and (why := spec.check(cfg, steps)):
            if why not in out:  # one line for the controllers that share a check
                out.append(why)
    return out


def check_consistency(cfg: ExoConfig) -> None:
    """Relations between fields, all in one place."""
    problems = []
    if cfg.nmpc.control_horizon > cfg.nmpc.prediction_horizon:
        problems.append(
            "nmpc.control_horizon: must be ≤ nmpc.prediction_horizon "
            f"({cfg.nmpc.control_horizon} > {cfg.nmpc.prediction_horizon})"
        )
    tr = cfg.trajectories
    if tr.family == "over_ankle" and tuple(tr.standing_com_offset) != (0.0, 0.0):
        problems.append("trajectories.standing_com_offset: the over_ankle family stands with the "
                        f"COM over the ankle (got {list(tr.standing_com_offset)}); set "
                        "trajectories.family: leaning")
    for name in ("knee_flexion_deg", "ankle_knee_ratio", "com_offset", "descent_fraction",
                 "hold_fraction", "foot_support", "standing_com_offset"):
        lo, hi = getattr(cfg.trajectories, name)
        if lo > hi:
            problems.append(f"trajectories.{name}: lower bound {lo} above upper bound {hi}")
    lo, hi = cfg.trajectories.knee_flexion_deg
    if lo < 0 or hi > 150:
        problems.append(f"trajectories.knee_flexion_deg: must lie within [0, 150] (got {lo}, {hi})")
    n_traj = cfg.trajectories.n_train + cfg.trajectories.n_eval
    for section in ("simulate", "evaluation"):
        tid = getattr(cfg, section).trajectory
        if tid >= n_traj:
            problems.append(f"{section}.trajectory: id {tid} out of range 0..{n_traj - 1}")
    sim = cfg.simulation
    for j, (a, b) in enumerate(zip(sim.joint_lower_deg, sim.joint_upper_deg, strict=True)):
        if a >= b:
            problems.append(f"simulation.joint_lower_deg: joint {j + 1} lower limit {a} ≥ upper {b}")
    if cfg.evaluation.trajectory < cfg.trajectories.n_train:
        problems.append(f"evaluation.trajectory: id {cfg.evaluation.trajectory} is a training "
                        f"trajectory; use one of {cfg.trajectories.n_train}..{n_traj - 1}")
    ds = cfg.dataset
    for tid in ds.trajectories or []:
        if tid >= cfg.trajectories.n_train:
            problems.append(f"dataset.trajectories: id {tid} is not a training trajectory "
                            f"(0..{cfg.trajectories.n_train - 1})")
    pop = cfg.evaluation.population
    for tid in pop.trajectories or []:
        if not cfg.trajectories.n_train <= tid < n_traj:
            problems.append(f"evaluation.population.trajectories: id {tid} is not a held-out "
                            f"trajectory ({cfg.trajectories.n_train}..{n_traj - 1})")
    for where, sa in (("dataset.sampling", ds.sampling), ("dagger.sampling", cfg.dagger.sampling)):
        if sa is not None:
            problems += _sampling_problems(where, sa)
    problems += _certify_problems(cfg)
    chosen = cfg.evaluation.controllers
    if chosen is not None:
        missing = [n for n in ("nmpc", "nmpc-dnn", "hybrid") if n not in chosen]
        if missing:
            problems.append(f"evaluation.controllers: must hold {', '.join(missing)} (the "
                            "report's figures compare them); add a baseline beside them")
        if len(set(chosen)) != len(chosen):
            problems.append("evaluation.controllers: a controller is listed twice")
    if cfg.dnn.data == "stream" and cfg.dnn.optimizer != "rprop":
        problems.append("dnn.data: 'stream' needs the full-batch optimizer (dnn.optimizer: "
                        f"rprop), not {cfg.dnn.optimizer!r}")
    hy = cfg.hybrid
    if hy.anti_windup and hy.integral_limit is None:
        problems.append("hybrid.integral_limit: required when hybrid.anti_windup is true")
    pl = cfg.trajectories.plausibility
    if pl.hip_min_deg >= pl.hip_max_deg:
        problems.append(f"trajectories.plausibility.hip_min_deg: {pl.hip_min_deg} is not below "
                        f"hip_max_deg {pl.hip_max_deg}")
    w = cfg.world
    if w is not None and w.actuation.delay_steps > cfg.nmpc.prediction_horizon:
        problems.append(f"world.actuation.delay_steps: a delay of {w.actuation.delay_steps} "
                        f"steps is longer than the NMPC's prediction horizon "
                        f"({cfg.nmpc.prediction_horizon}); the prediction cannot cover it")
    if not problems:  # a controller's own check reads fields the lines above may refuse
        problems += _controller_problems(cfg)
    if problems:
        raise ConfigError(problems)
    squat_family(cfg.trajectories)  # draws the family once (cached): ConfigError if it cannot
