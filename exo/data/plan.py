"""The rollout plan of a dataset: which runs, on which body, squat, step and disturbance.

:func:`plan` is gen-data's grid ``dataset.trajectories × bodies × cycle_times ×
control_steps`` in that nesting order (run ``i`` has seed ``dataset.seed + i``), or, with
``dataset.sampling``, draws over the population (:func:`sample_plan`, also DAgger's).
"""

from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass

import numpy as np
from scipy.stats import qmc

from exo.config.cache_keys import content_hash
from exo.config.schema import ExoConfig, Sampling
from exo.core.errors import ExoError
from exo.motion.recorded import recorded_trajectory, reference_label, reference_spec


@dataclass(frozen=True)
class RunSpec:
    """One planned rollout."""

    run_id: int
    trajectory: int
    mass: float
    height: float
    cycle_time: float
    control_step: float
    seed: int
    n_samples: int
    disturbance_scale: float = 0.0
    """Factor on the config's disturbance amplitudes (0: no disturbance)."""
    disturbance_phase: float = 0.0
    """Added to every disturbance term's phase, rad."""
    recorded: str = ""
    """A recorded squat (``FILE`` or ``FILE:CYCLE``, ``dataset.recorded``) instead of
    ``trajectory`` (then −1); its own duration is ``cycle_time``."""

    def identity(self) -> dict:
        """The fields that tell runs apart (``recorded`` only when set: a plan without
        recorded squats hashes as it did before they existed)."""
        d = asdict(self)
        if d["recorded"]:
            d["recorded"] = reference_label(d["recorded"])  # by content, not by path
        else:
            del d["recorded"]
        return d



def plan(cfg: ExoConfig) -> list[RunSpec]:
    """The rollouts: the grid, or ``dataset.sampling``'s draws over the population, then
    every ``dataset.recorded`` squat at every control step."""
    ds = cfg.dataset
    if ds.sampling is not None:
        return with_recorded(cfg, sample_plan(cfg, ds.sampling))
    tids = ds.trajectories if ds.trajectories is not None else range(cfg.trajectories.n_train)
    specs = []
    grid = itertools.product(tids, ds.bodies, ds.cycle_times, ds.control_steps)
    scale = 1.0 if ds.disturbance else 0.0
    for i, (tid, body, tc, h) in enumerate(grid):
        n = round(ds.cycles_per_run * tc / h)
        specs.append(RunSpec(i, int(tid), body.mass, body.height, float(tc), float(h),
                             ds.seed + i, n, scale))
    return with_recorded(cfg, specs)


def with_recorded(cfg: ExoConfig, specs: list[RunSpec]) -> list[RunSpec]:
    """``specs`` and, after them, each ``dataset.recorded`` squat at each control step
    (run ids and seeds continuing), its duration from the file (:mod:`exo.motion.recorded`)."""
    ds, sim = cfg.dataset, cfg.simulation
    out = list(specs)
    for e in ds.recorded:
        spec = reference_spec(e)
        for h in ds.control_steps:
            traj = recorded_trajectory(spec, cfg.motion, height=e.body.height, step=h,
                                       lower_deg=sim.joint_lower_deg, upper_deg=sim.joint_upper_deg)
            i = len(out)
            out.append(RunSpec(i, -1, e.body.mass, e.body.height, traj.cycle_time, float(h),
                               ds.seed + i, round(traj.cycle_time / h),
                               1.0 if ds.disturbance else 0.0, recorded=spec))
    return out


def sample_plan(cfg: ExoConfig, sa: Sampling, seed: int | None = None) -> list[RunSpec]:
    """``sa.runs`` rollouts drawn as ``sa`` says: height, BMI, cycle time,
    disturbance amplitude and phase from one scrambled Latin hypercube (seeded), the
    disturbance's on/off, the trajectory and the control step from a generator of the
    same seed.  Heights, masses and times are rounded (to 0.1 mm, 0.1 kg, 1 ms) so plans print and hash
    stably."""
    ds = cfg.dataset
    seed = sa.seed if seed is None else seed
    runs = sa.runs
    tids = ds.trajectories if ds.trajectories is not None else range(cfg.trajectories.n_train)
    tids = [int(t) for t in tids]
    u = qmc.LatinHypercube(d=5, seed=np.random.default_rng(seed)).random(runs)
    rng = np.random.default_rng([seed, 1])

    def span(r, x):
        return r[0] + (r[1] - r[0]) * x

    specs = []
    for i in range(runs):
        h = round(float(span(sa.heights, u[i, 0])), 4)
        mass = round(float(span(sa.bmi, u[i, 1])) * h * h, 1)
        if sa.cycle_time_scale == "log":
            lo, hi = np.log(sa.cycle_times[0]), np.log(sa.cycle_times[1])
            tc = round(float(np.exp(lo + (hi - lo) * u[i, 2])), 3)
        else:
            tc = round(float(span(sa.cycle_times, u[i, 2])), 3)
        on = rng.random() < sa.disturbance_share
        scale = round(float(span(sa.disturbance_scales, u[i, 3])), 3) if on else 0.0
        phase = round(float(2 * np.pi * u[i, 4]), 4) if on else 0.0
        tid = tids[int(rng.integers(len(tids)))]
        step = float(ds.control_steps[int(rng.integers(len(ds.control_steps)))])
        n = round(ds.cycles_per_run * tc / step)
        specs.append(RunSpec(i, tid, mass, h, tc, step, ds.seed + seed * 100_003 + i, n,
                             scale, phase))
    return specs


def check_plan(specs: list[RunSpec]) -> None:
    """One line for a plan with no run (an empty grid dimension)."""
    if not specs:
        raise ExoError("dataset: the plan has zero runs (dataset.trajectories, bodies, "
                       "cycle_times and control_steps must all be non-empty)")


def plan_hash(specs: list[RunSpec]) -> str:
    """The plan's identity (recorded in the dataset and its work folder)."""
    return content_hash([s.identity() for s in specs])
