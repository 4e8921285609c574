"""A seeded family of physically plausible squat reference trajectories (SPEC §7).

The paper took 25 trajectories from InfiniteForm (still images, not available here), so we
synthesise them.  A squat is a path in joint space parametrised by a phase ``s ∈ [0, 1]``
(0 standing, 1 at the bottom):

* knee flexion ``θ2 = s · K`` with peak ``K`` in ``knee_flexion_deg``;
* ankle dorsiflexion ``90° − θ1 = s · a K`` with ``a`` in ``ankle_knee_ratio``;
* the hip angle ``θ3`` chosen in closed form so that the whole-body COM lies ``s · c · H``
  ahead of the ankle (``c`` in ``com_offset``), i.e. over the foot all the way down.

Because Winter's segment masses scale with body mass and lengths with height, the COM
condition in units of ``H`` does not depend on the body: one trajectory fits every body.

In time, each cycle of length ``T`` stands still for ``stand_fraction · T``, descends,
holds at the bottom for ``hold · T`` and rises again; each move follows the quintic
``10x³ − 15x⁴ + 6x⁵`` so angles, velocities and accelerations are continuous, and velocity
and acceleration vanish at each turn.  Derivatives are exact (CasADi differentiates the
path ``θ(s)``), so the human 'brain' gets consistent ``θ̈_ref``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cache, lru_cache

import casadi as ca
import numpy as np

from exo.config.schema import Trajectories
from exo.core.errors import ConfigError
from exo.model.chain import WINTER_COM, WINTER_LENGTH, WINTER_MASS

_MAX_DRAWS = 10_000


@dataclass(frozen=True)
class SquatShape:
    """The parameters of one squat (angles in degrees, times as fractions of a cycle)."""

    knee_flexion_deg: float
    ankle_knee_ratio: float
    com_offset: float
    descent_fraction: float
    hold_fraction: float
    stand_fraction: float
    standing_com_offset: float = 0.0
    """COM ahead of the ankle standing (the ``leaning`` family; 0: over the ankle)."""


@cache
def _path_function(leaning: bool = False) -> ca.Function:
    """``(s, knee_rad, ratio, com_offset, standing_com_offset) -> (θ, dθ/ds, d²θ/ds²,
    arccos argument)``; the COM goes from ``standing_com_offset`` (``leaning``; else 0) to
    ``com_offset`` (× H) ahead of the ankle as ``s`` goes from 0 to 1.  The over-the-ankle
    path keeps its own expression (``Σm · s · c``, not ``Σm (0 + s (c − 0))``, which evaluate
    1 ulp apart), so its references, and every dataset made from them, stay bit for bit."""
    s, knee, ratio, c, c0 = (ca.SX.sym(n) for n in ("s", "knee", "ratio", "c", "c0"))
    # Σ m × the COM's offset, associated as before the leaning family existed
    mx = sum(WINTER_MASS) * (c0 + s * (c - c0)) if leaning else sum(WINTER_MASS) * s * c
    m = WINTER_MASS
    L = WINTER_LENGTH
    Lc = tuple(f * li for f, li in zip(WINTER_COM, L, strict=True))
    th2 = s * knee
    th1 = np.pi / 2 - s * ratio * knee
    phi1, phi2 = th1, th1 + th2
    # Σ m_i x_i = (Σ m) x_c, solved for cos φ3 (unit body: M = 1 kg, H = 1 m).
    rhs = (mx - m[0] * Lc[0] * ca.cos(phi1)
           - m[1] * (L[0] * ca.cos(phi1) + Lc[1] * ca.cos(phi2))
           - m[2] * (L[0] * ca.cos(phi1) + L[1] * ca.cos(phi2)))
    arg = rhs / (m[2] * Lc[2])
    phi3 = ca.acos(arg)
    th = ca.vertcat(th1, th2, phi3 - phi2)
    d1 = ca.jacobian(th, s)
    d2 = ca.jacobian(d1, s)
    return ca.Function("squat_path", [s, knee, ratio, c, c0], [th, d1, d2, arg])


def _quintic(x: np.ndarray):
    """Smoothstep 10x³ − 15x⁴ + 6x⁵ and its first two derivatives in x."""
    return (x**3 * (10 - 15 * x + 6 * x**2),
            30 * x**2 * (1 - x) ** 2,
            60 * x * (1 - x) * (1 - 2 * x))


class SquatTrajectory:
    """One squat reference, repeated every ``cycle_time`` seconds.

    Parameters
    ----------
    shape
        The squat's parameters.
    cycle_time
        Duration of one full squat cycle (stand, down, hold, up), s.
    """

    def __init__(self, shape: SquatShape, cycle_time: float):
        self.shape = shape
        self.cycle_time = float(cycle_time)
        self._path = _path_function(shape.standing_com_offset != 0.0)

    def phase_bounds(self) -> tuple[float, float, float, float, float]:
        """Cycle fractions where the descent starts (a), ends (b), the ascent starts (c),
        and the descent and ascent durations."""
        sh = self.shape
        move = 1.0 - sh.stand_fraction - sh.hold_fraction
        t_down = sh.descent_fraction * move
        a = sh.stand_fraction
        b = a + t_down
        return a, b, b + sh.hold_fraction, t_down, move - t_down

    def phase(self, t: np.ndarray):
        """Phase ``s(t)`` and its time derivatives ``ṡ, s̈``."""
        T = self.cycle_time
        tau = np.mod(np.asarray(t, float), T) / T
        a, b, c, t_down, t_up = self.phase_bounds()
        s = np.zeros_like(tau)
        sd = np.zeros_like(tau)
        sdd = np.zeros_like(tau)
        down = (tau >= a) & (tau < b)
        x = (tau[down] - a) / t_down
        p, dp, ddp = _quintic(x)
        s[down], sd[down], sdd[down] = p, dp / (t_down * T), ddp / (t_down * T) ** 2
        hold = (tau >= b) & (tau < c)
        s[hold] = 1.0
        up = tau >= c
        x = (tau[up] - c) / t_up
        p, dp, ddp = _quintic(x)
        s[up], sd[up], sdd[up] = 1 - p, -dp / (t_up * T), -ddp / (t_up * T) ** 2
        return s, sd, sdd

    def joint_path(self, s: np.ndarray):
        """Angles along the path and their derivatives in ``s``, each (N, 3), plus the
        arccos argument of the hip solution (plausible only well inside (−1, 1))."""
        sh = self.shape
        s = np.atleast_1d(np.asarray(s, float))
        fm = self._path.map(s.size)
        th, d1, d2, arg = fm(s[None, :], np.radians(sh.knee_flexion_deg),
                             sh.ankle_knee_ratio, sh.com_offset, sh.standing_com_offset)
        return np.array(th).T, np.array(d1).T, np.array(d2).T, np.array(arg).ravel()

    def key_postures(self) -> np.ndarray:
        """Standing, halfway down and at the bottom (3, 3), rad: where the plant's modes
        are taken."""
        return self.joint_path(np.array([0.0, 0.5, 1.0]))[0]

    def evaluate(self, t: np.ndarray):
        """Reference ``θ, θ̇, θ̈`` at times ``t``, each of shape (N, 3), radians.

        The path ``θ(s)`` and its ``s``-derivatives come from :func:`path_table`, a
        quintic Hermite interpolant of the exact CasADi path (error below 1e-12 rad,
        ``tests/test_trajectories.py``), so a long run's reference at every RK4 stage
        costs a fraction of a µs per point instead of a CasADi evaluation each."""
        s, sd, sdd = self.phase(t)
        th, d1, d2 = path_table(self.shape).evaluate(s)
        return th, d1 * sd[:, None], d2 * (sd**2)[:, None] + d1 * sdd[:, None]

    def symbolic(self, t: ca.SX) -> ca.SX:
        """``(θ, θ̇, θ̈)`` (9) as a CasADi expression of ``t``: the same reference as
        :meth:`evaluate`, for a variable-step integrator that samples it where it likes."""
        sh, T = self.shape, self.cycle_time
        tau = ca.fmod(t, T) / T
        a, b, c, t_down, t_up = self.phase_bounds()
        xd = (tau - a) / t_down
        xu = (tau - c) / t_up
        pd, dpd, ddpd = _quintic(xd)
        pu, dpu, ddpu = _quintic(xu)
        down = ca.logic_and(tau >= a, tau < b)
        hold = ca.logic_and(tau >= b, tau < c)
        up = tau >= c
        s = ca.if_else(down, pd, ca.if_else(hold, 1.0, ca.if_else(up, 1 - pu, 0.0)))
        sd = ca.if_else(down, dpd / (t_down * T), ca.if_else(up, -dpu / (t_up * T), 0.0))
        sdd = ca.if_else(down, ddpd / (t_down * T) ** 2,
                         ca.if_else(up, -ddpu / (t_up * T) ** 2, 0.0))
        th, d1, d2, _ = self._path(s, np.radians(sh.knee_flexion_deg), sh.ankle_knee_ratio,
                                   sh.com_offset, sh.standing_com_offset)
        return ca.vertcat(th, d1 * sd, d2 * sd**2 + d1 * sdd)


class _PathTable:
    """Quintic Hermite interpolation of ``θ(s)`` on ``s ∈ [0, 1]`` from the exact values,
    first and second derivatives at ``n`` nodes: ``θ``, ``dθ/ds`` and ``d²θ/ds²`` are the
    interpolant's own, so they stay consistent with each other."""

    def __init__(self, traj: SquatTrajectory, n: int = 2049):
        self.n = n
        self.h = 1.0 / (n - 1)
        nodes = np.linspace(0.0, 1.0, n)
        # C-contiguous (the loop's library reads them as rows of 3)
        self.p, self.m, self.a = (np.ascontiguousarray(v, float) for v in traj.joint_path(nodes)[:3])

    def evaluate(self, s: np.ndarray):
        return hermite5(self.p, self.m, self.a, s)


def hermite5(p: np.ndarray, m: np.ndarray, a: np.ndarray, s: np.ndarray):
    """Quintic Hermite interpolation on ``n`` uniform nodes over ``s ∈ [0, 1]`` (clipped)
    from the values ``p``, first ``m`` and second ``a`` derivatives in ``s`` at the nodes,
    each (n, k): the interpolant's value and its first two derivatives at ``s``, (N, k)."""
    n = len(p)
    h = 1.0 / (n - 1)
    s = np.clip(np.asarray(s, float), 0.0, 1.0)
    k = np.minimum((s / h).astype(int), n - 2)
    u = (s - k * h) / h
    p0, p1 = p[k], p[k + 1]
    m0, m1 = m[k] * h, m[k + 1] * h
    a0, a1 = a[k] * h * h, a[k + 1] * h * h
    u = u[:, None]
    u2, u3 = u * u, u * u * u
    u4, u5 = u3 * u, u3 * u2
    H = (1 - 10 * u3 + 15 * u4 - 6 * u5, u - 6 * u3 + 8 * u4 - 3 * u5,
         0.5 * u2 - 1.5 * u3 + 1.5 * u4 - 0.5 * u5, 0.5 * u3 - u4 + 0.5 * u5,
         -4 * u3 + 7 * u4 - 3 * u5, 10 * u3 - 15 * u4 + 6 * u5)
    dH = (-30 * u2 + 60 * u3 - 30 * u4, 1 - 18 * u2 + 32 * u3 - 15 * u4,
          u - 4.5 * u2 + 6 * u3 - 2.5 * u4, 1.5 * u2 - 4 * u3 + 2.5 * u4,
          -12 * u2 + 28 * u3 - 15 * u4, 30 * u2 - 60 * u3 + 30 * u4)
    ddH = (-60 * u + 180 * u2 - 120 * u3, -36 * u + 96 * u2 - 60 * u3,
           1 - 9 * u + 18 * u2 - 10 * u3, 3 * u - 12 * u2 + 10 * u3,
           -24 * u + 84 * u2 - 60 * u3, 60 * u - 180 * u2 + 120 * u3)
    coef = (p0, m0, a0, a1, m1, p1)
    th = sum(b * c for b, c in zip(H, coef, strict=True))
    d1 = sum(b * c for b, c in zip(dH, coef, strict=True)) / h
    d2 = sum(b * c for b, c in zip(ddH, coef, strict=True)) / (h * h)
    return th, d1, d2


@lru_cache(maxsize=64)
def path_table(shape: SquatShape) -> _PathTable:
    """The path's interpolation table of ``shape`` (built once per process)."""
    return _PathTable(SquatTrajectory(shape, 1.0))


def _draw_shape(rng: np.random.Generator, cfg: Trajectories) -> SquatShape:
    def u(r):
        return float(rng.uniform(r[0], r[1]))

    shape = SquatShape(
        knee_flexion_deg=u(cfg.knee_flexion_deg),
        ankle_knee_ratio=u(cfg.ankle_knee_ratio),
        com_offset=u(cfg.com_offset),
        descent_fraction=u(cfg.descent_fraction),
        hold_fraction=u(cfg.hold_fraction),
        stand_fraction=cfg.stand_fraction,
    )
    if cfg.family == "leaning":  # drawn last: the over_ankle family's draws stay as they were
        shape = replace(shape, standing_com_offset=u(cfg.standing_com_offset))
    return shape


def is_plausible(shape: SquatShape, cfg: Trajectories, n: int = 101) -> bool:
    """COM over the foot (by construction) with a real hip solution and a hip angle
    that a person can take (``trajectories.plausibility``) along the whole path."""
    traj = SquatTrajectory(shape, 1.0)
    th, _, _, arg = traj.joint_path(np.linspace(0, 1, n))
    heel, toe = cfg.foot_support
    lim = cfg.plausibility
    hip = np.degrees(th[:, 2])
    inside = (heel <= min(0.0, shape.standing_com_offset)
              and max(shape.com_offset, shape.standing_com_offset) <= toe)
    return bool(inside and np.all(np.abs(arg) < lim.max_hip_argument)
                and np.all(hip > lim.hip_min_deg) and np.all(hip < lim.hip_max_deg))


@lru_cache(maxsize=32)
def _family(cfg: Trajectories) -> tuple[SquatShape, ...]:
    rng = np.random.default_rng(cfg.seed)
    shapes: list[SquatShape] = []
    total = cfg.n_train + cfg.n_eval
    for _ in range(_MAX_DRAWS):
        shape = _draw_shape(rng, cfg)
        if is_plausible(shape, cfg):
            shapes.append(shape)
            if len(shapes) == total:
                return tuple(shapes)
    raise ConfigError([f"trajectories: only {len(shapes)} of {total} plausible squats in "
                       f"{_MAX_DRAWS} draws; widen the ranges or trajectories.plausibility"])


def squat_family(cfg: Trajectories) -> list[SquatShape]:
    """All shapes: ids ``0..n_train−1`` for training, then ``n_eval`` held-out ones."""
    return list(_family(cfg))


def reference(cfg: Trajectories, trajectory_id: int, cycle_time: float) -> SquatTrajectory:
    shapes = squat_family(cfg)
    if not 0 <= trajectory_id < len(shapes):
        raise ValueError(f"trajectory id {trajectory_id} out of range 0..{len(shapes) - 1}")
    return SquatTrajectory(shapes[trajectory_id], cycle_time)
