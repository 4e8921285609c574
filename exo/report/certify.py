"""Sampling-based certificates: P(a run stays within bounds) ≥ 1 − ε at confidence 1 − δ.

The runs are i.i.d. draws from ``certify:``'s distribution (:func:`draw_case`); a run
*passes* for a controller when it is stable and its RMS(T_int − T_intd) / RMS(T_intd) is
within the bounds at every joint.  With k failures in n runs, the exact one-sided
Clopper–Pearson bound (:func:`lower_bound`) says: with probability ≥ 1 − δ over the draws,
the true pass probability p is at least ``beta.ppf(δ, n − k, k + 1)``.  The controller is
*certified* when that bound reaches 1 − ε.

Two designs:

- **fixed** (the default): N = :func:`runs_needed` (ε, δ) runs, fixed before any is seen
  (N = ⌈ln δ / ln(1 − ε)⌉ when none may fail: 688 for ε = 1 %, δ = 10⁻³); the bound is
  reported whatever the outcome.
- **sequential** (``--until-certified``): drawing more runs *because* some failed breaks
  the fixed-N guarantee (testing after every run at δ certifies a slightly-too-bad
  controller far more often than δ).  So the looks are fixed in advance
  (:func:`schedule`): L looks at n_1 < … < n_L ≤ ``max_runs``, look j at the first n
  where j − 1 failures still certify at level δ/L; each look tests at δ/L, and the union
  bound makes the probability that *any* look certifies a controller with p < 1 − ε at
  most L · δ/L = δ, whatever rule decides to stop.  The bound reported at the stopping
  look is valid for the same reason.  The price: the first look needs more runs than N.
"""

from __future__ import annotations

import math
import shlex
from dataclasses import dataclass

import numpy as np
from scipy.stats import beta

from exo.config.schema import Body, Case
from exo.core.errors import ExoError
from exo.evaluate.population import compact_metrics, worker_setup
from exo.pipeline.consistency import rounded
from exo.pipeline.load import ExoConfig
from exo.sim.case import configured_case
from exo.sim.simulator import simulate

# -- the bound --------------------------------------------------------------------------


def _check_level(epsilon: float, delta: float) -> None:
    for name, v in (("epsilon", epsilon), ("confidence", 1 - delta)):
        if not 0 < v < 1 or not math.isfinite(v):
            raise ExoError(f"{name}: must lie strictly between 0 and 1 (got {v})")


def lower_bound(n: int, failures: int, delta: float) -> float:
    """The exact one-sided Clopper–Pearson lower confidence bound (level 1 − δ) on the
    success probability after ``failures`` failures in ``n`` runs (0 when all failed)."""
    if not 0 <= failures <= n:
        raise ValueError(f"failures {failures} outside 0..{n}")
    if failures == n:
        return 0.0
    if failures == 0:  # beta(n, 1) has the closed-form quantile δ^(1/n)
        return float(delta ** (1.0 / n))
    return float(beta.ppf(delta, n - failures, failures + 1))


def runs_needed(epsilon: float, delta: float, failures: int = 0) -> int:
    """The fewest runs whose Clopper–Pearson bound reaches 1 − ε with ``failures``
    failures among them (failures = 0: ⌈ln δ / ln(1 − ε)⌉)."""
    _check_level(epsilon, delta)
    target = 1.0 - epsilon

    def ok(n: int) -> bool:
        return lower_bound(n, failures, delta) >= target

    # no failure needs n0 = ⌈ln δ / ln(1 − ε)⌉; any failure needs more, so n0 − 1 fails
    lo = max(failures, math.ceil(math.log(delta) / math.log1p(-epsilon)) - 1)
    while lo > failures and ok(lo):  # the closed form's floating-point rounding
        lo -= 1
    hi, step = lo + 1, 1
    while not ok(hi):  # gallop up, then bisect: the bound grows with n
        lo, hi, step = hi, hi + step, step * 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


@dataclass(frozen=True)
class Design:
    """When the certificate is decided: the run counts it looks at and the level of each
    look (fixed: one look at level δ; sequential: L looks at δ/L)."""

    kind: str  # "fixed" | "sequential"
    epsilon: float
    delta: float
    looks: tuple[int, ...]

    @property
    def delta_per_look(self) -> float:
        return self.delta / len(self.looks)

    @property
    def max_failures(self) -> int:
        """The most failures that can still be certified (at the last look)."""
        return len(self.looks) - 1 if self.kind == "sequential" else 0

    def bound(self, n: int, failures: int) -> float:
        return lower_bound(n, failures, self.delta_per_look)

    def certified(self, n: int, failures: int) -> bool:
        return self.bound(n, failures) >= 1.0 - self.epsilon

    def to_dict(self) -> dict:
        # rounded to 12 digits: 1 − 0.999 is 0.0010000000000000009 in binary
        return {"kind": self.kind, "epsilon": self.epsilon, "delta": round(self.delta, 12),
                "confidence": round(1.0 - self.delta, 12), "looks": list(self.looks),
                "delta_per_look": self.delta_per_look}


def schedule(epsilon: float, delta: float, max_runs: int, sequential: bool = False) -> Design:
    """The fixed design (N runs), or the sequential one: as many looks L as fit in
    ``max_runs``, look j (j = 1..L) at :func:`runs_needed` (ε, δ/L, j − 1)."""
    _check_level(epsilon, delta)
    if not sequential:
        n = runs_needed(epsilon, delta)
        if n > max_runs:
            raise ExoError(f"certify.max_runs: {max_runs} is below the {n} runs that ε = {epsilon}"
                           f", δ = {delta:g} need; raise it or loosen ε/δ")
        return Design("fixed", epsilon, delta, (n,))
    # the last look's n grows with L (more failures at a smaller level): bisect for the most
    # looks whose last one still fits in max_runs
    def last(n_looks: int) -> int:
        return runs_needed(epsilon, delta / n_looks, n_looks - 1)

    if last(1) > max_runs:
        raise ExoError(f"certify.max_runs: {max_runs} is below the {last(1)} runs that "
                       f"ε = {epsilon}, δ = {delta:g} need; raise it")
    lo, hi = 1, 2
    while last(hi) <= max_runs:
        lo, hi = hi, hi * 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if last(mid) <= max_runs else (lo, mid)
    looks = tuple(runs_needed(epsilon, delta / lo, j) for j in range(lo))
    return Design("sequential", epsilon, delta, looks)


# -- the distribution -------------------------------------------------------------------


def held_out(cfg: ExoConfig) -> list[int]:
    ce, tr = cfg.certify, cfg.trajectories
    return list(ce.trajectories) if ce.trajectories is not None else list(
        range(tr.n_train, tr.n_train + tr.n_eval))


def draw_case(cfg: ExoConfig, index: int) -> Case:
    """The ``index``-th run of the certificate's distribution: its own generator, seeded
    by (``certify.seed``, ``index``), so a run never depends on N, the order or the
    worker that runs it.  Values are rounded to 12 significant digits so that the case's
    ``exo simulate`` command, printed in decimal, is exactly the same case."""
    ce = cfg.certify
    rng = np.random.default_rng([ce.seed, index])
    u = rng.random(8)

    def pick(lo_hi, x):
        lo, hi = lo_hi
        return rounded(lo + (hi - lo) * x)

    if ce.bodies is not None:
        body = ce.bodies[min(int(u[0] * len(ce.bodies)), len(ce.bodies) - 1)]
    else:
        h = pick(ce.heights, u[0])
        body = Body(mass=rounded(pick(ce.bmi, u[1]) * h * h), height=h)
    lo, hi = ce.cycle_times
    tc = rounded(lo * (hi / lo) ** u[2]) if ce.cycle_time_scale == "log" else pick(ce.cycle_times, u[2])
    tids = held_out(cfg)
    tid = tids[min(int(u[3] * len(tids)), len(tids) - 1)]
    a = ce.initial_offset_deg
    offset = tuple(rounded(v) for v in rng.uniform(-a, a, 3)) if a > 0 else (0.0,) * 3
    return Case(body=body, cycle_time=tc, n_cycles=ce.n_cycles, trajectory=tid,
                control_step=ce.control_step or cfg.evaluation.control_step, disturbance=True,
                disturbance_scale=pick(ce.disturbance_scales, u[4]),
                disturbance_phase=pick(ce.disturbance_phase, u[5]),
                initial_offset_deg=offset,
                world_tag=f"certify {ce.seed} run {index}" if cfg.world is not None else "",
                controller="none")


def error_bounds(cfg: ExoConfig) -> tuple[float, float, float]:
    return cfg.certify.error_bounds or cfg.evaluation.population.error_bounds


def passes(metrics: dict, bounds) -> bool:
    """Stable, and within ``bounds`` at every joint."""
    rel = metrics.get("relative_tracking_error")
    return (metrics["outcome"] == "ok" and rel is not None
            and bool(np.all(np.asarray(rel) <= np.asarray(bounds))))


def reproduce_command(config_args: list[str], case: Case, controller: str,
                      model: str | None = None) -> str:
    """The ``exo simulate`` command line that runs ``case`` with ``controller`` again."""
    args = ["exo", "simulate", *config_args, "--controller", controller,
            "--mass", repr(case.body.mass), "--height", repr(case.body.height),
            "--cycle-time", repr(case.cycle_time), "--cycles", str(case.n_cycles),
            "--trajectory", str(case.trajectory), "--control-step", repr(case.control_step),
            "--disturbance" if case.disturbance else "--no-disturbance",
            "--disturbance-scale", repr(case.disturbance_scale),
            "--disturbance-phase", repr(case.disturbance_phase),
            # always given: the config (or a --set) may hold other defaults for exo simulate
            "--offset", ",".join(repr(v) for v in case.initial_offset_deg),
            "--world-tag", case.world_tag]
    if model is not None and controller in ("nmpc-dnn", "hybrid"):
        args += ["--model", model]
    return shlex.join(args)


# -- the worker side --------------------------------------------------------------------

_WORKER: dict = {}


def _certified(cfg: ExoConfig):
    return cfg.certify.controllers


def init_worker(cfg_json: str, policy, input_set: str | None) -> None:
    """Build the kernels and every certified controller once per worker process."""
    _WORKER.update(worker_setup(cfg_json, policy, input_set, _certified))


def run_index(index: int) -> dict:
    """Run draw ``index`` for the human alone and every controller; what each kept."""
    cfg, kernels = _WORKER["cfg"], _WORKER["kernels"]
    c = draw_case(cfg, index)
    case = configured_case(cfg, c)
    alone = simulate(case, None, kernels)
    bounds = error_bounds(cfg)
    out: dict = {"index": index, "case": c.model_dump(mode="json", exclude={"controller"}),
                 "controllers": {}}
    for name, ctl in _WORKER["controllers"].items():
        m = compact_metrics(simulate(case, ctl, kernels), alone)
        out["controllers"][name] = {**m, "passed": passes(m, bounds)}
    return out


# -- the certificate --------------------------------------------------------------------


def decide(design: Design, runs: list[dict], controllers: list[str]) -> dict[str, dict]:
    """Per controller, on the first ``len(runs)`` draws: runs, failures, the bound, and
    whether it is certified, not certifiable (more failures than the design can take) or
    still open."""
    n = len(runs)
    out = {}
    for name in controllers:
        k = sum(not r["controllers"][name]["passed"] for r in runs)
        ok = design.certified(n, k)
        if design.kind == "fixed" or ok:
            state = "certified" if ok else "not certified"
        else:  # sequential: decided once no later look can certify it
            state = "not certifiable" if k > design.max_failures or n >= design.looks[-1] else "open"
        out[name] = {"runs": n, "failures": k, "lower_bound": design.bound(n, k),
                     "certified": ok, "state": state}
    return out


def failure_reason(m: dict, bounds) -> str:
    if m["outcome"] != "ok":
        return f"diverged: {m.get('reason') or 'unstable'}"
    rel = np.asarray(m["relative_tracking_error"])
    over = [f"{j} {r:.3f} > {b:g}" for j, r, b in zip(("ankle", "knee", "hip"), rel, bounds,
                                                     strict=True) if r > b]
    return "error above bound: " + ", ".join(over)
