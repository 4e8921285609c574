"""Is the NMPC closed loop stable: the loop linearised at standing, before any run.

:func:`closed_loop_check` linearises one control step of plant + controller at rest and
returns its spectral radius (:class:`LoopCheck`); :func:`loop_warnings` runs it over a
run's body and step conditions (the extremes of many: :func:`extreme_conditions`) and says
which loops would grow.  How fast the plant itself is, and the RK4 step that follows from
it, is :mod:`exo.model.plant_modes` (below the simulator).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from exo.config.schema import ExoConfig
from exo.hybrid.expert import NmpcController
from exo.motion.trajectories import squat_family
from exo.nmpc.kernels import Kernels
from exo.sim.case import SimCase, make_case
from exo.sim.metrics import REVERSAL_MOVE, reversal_share
from exo.sim.protocol import Controller, Observation
from exo.sim.simulator import load_case_constants, simulate

PROBE_CYCLE_TIME = 2.0  # s


@dataclass(frozen=True)
class LoopCheck:
    """The NMPC closed loop linearised at the standing posture (one control step)."""

    spectral_radius: float  # of the discrete closed-loop map; ≥ 1: unstable
    dominant: complex  # its eigenvalue of largest modulus
    control_step: float

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def growth_rate(self) -> float:
        """``ln ρ / h``: how fast the dominant mode grows (> 0) or decays (< 0), 1/s."""
        return float(np.log(max(self.spectral_radius, 1e-300))) / self.control_step

    @property
    def time_constant(self) -> float:
        """How long the slowest mode takes to decay by e, s (inf when unstable)."""
        if self.spectral_radius >= 1.0:
            return float("inf")
        return -self.control_step / float(np.log(self.spectral_radius))

    @property
    def frequency_hz(self) -> float:
        """Oscillation frequency of the dominant mode, Hz."""
        return abs(float(np.angle(self.dominant))) / (2 * np.pi * self.control_step)


def closed_loop_check(case: SimCase, controller: Controller, kernels: Kernels,
                      eps: float = 1e-6) -> LoopCheck:
    """Linearise the closed loop ``z_{k+1} = Φ(z_k)`` at rest in the case's starting
    posture by central finite differences and return its spectral radius.

    ``z = (x_h, x_R, T̂_int, T_R(k−1))`` (18 numbers): the plant's state and the
    controller's memory of the last applied torque (the NMPC's move bound and cost are
    relative to it).  ``Φ`` observes the state, calls the controller once and integrates
    the plant (no disturbance, the reference standing still) over one control step with
    the case's own substeps.  At rest upright every gravity torque vanishes, so ``z = 0``
    offsets is an equilibrium; ``ρ(∂Φ/∂z) ≥ 1`` means the loop cannot hold it, and a
    ``ρ`` close to 1 with a fast oscillation means it will ring under any excitation.
    The controller must be memoryless apart from ``T_R(k−1)`` (the NMPC); it is reset
    first.  An offset-free NMPC's disturbance estimate is not among the states (every call
    is the first after a reset, so d̂ stays 0): this is the plain NMPC's loop, and the
    chatter probe (:func:`chatter_probe`) is what runs the offset-free one.
    """
    q0 = np.array([np.pi / 2, 0.0, 0.0])  # upright, whatever the squat starts from (a
    # leaning or a recorded one stands with gravity torques, which z = 0 offsets would not hold)
    ps, ob = kernels.plant_step, kernels.observe
    a, res = ps.arg, ps.res
    nc = case.plant_calls
    load_case_constants(kernels, case, disturbance=False)
    a["ref"][:] = np.tile(np.concatenate([q0, np.zeros(6)]), len(a["ref"]) // 9)
    a["t0"][:] = 0.0
    z0 = np.zeros(18)
    z0[0:3] = z0[6:9] = q0
    controller.reset(case)

    def phi(z: np.ndarray) -> np.ndarray:
        ob.arg["xh"][:], ob.arg["xr"][:] = z[0:6], z[6:12]
        ob()
        obs = Observation.make(0.0, z[6:9], z[9:12], ob.res["T_int"], ob.res["T_intd"],
                               z[15:18], case.lever_arm)
        u = np.array(controller.step(obs), float)
        a["xh"][:], a["xr"][:], a["tfelt"][:] = z[0:6], z[6:12], z[12:15]
        a["u"][:] = u
        for _ in range(nc):
            ps()
            a["xh"][:], a["xr"][:], a["tfelt"][:] = res["xh_next"], res["xr_next"], res["tfelt_next"]
        return np.concatenate([a["xh"], a["xr"], a["tfelt"], u])

    J = np.zeros((18, 18))
    for i in range(18):
        step = eps * (100.0 if i >= 12 else 1.0)  # torques (N·m) on a coarser scale
        dz = np.zeros(18)
        dz[i] = step
        J[:, i] = (phi(z0 + dz) - phi(z0 - dz)) / (2 * step)
    ev = np.linalg.eigvals(J)
    k = int(np.argmax(np.abs(ev)))
    controller.reset(case)
    return LoopCheck(float(np.abs(ev[k])), complex(ev[k]), case.control_step)


def chatter_probe(cfg: ExoConfig, controller: NmpcController, mass: float, height: float,
                  control_step: float) -> np.ndarray:
    """Per joint, the largest share (%) of moves that reverse sign with |Δu| > 1 N·m over
    the probe squats (:func:`probe_trajectories`, one :data:`PROBE_CYCLE_TIME` cycle, no
    disturbance): the move-bound-sized limit cycle at the Nyquist frequency that a loop
    linearised at standing can miss (it lives in bent postures).  About 0.1 s per squat
    at 2 ms."""
    worst = np.zeros(3)
    for tid in probe_trajectories(cfg):
        case = make_case(cfg, mass=mass, height=height, cycle_time=PROBE_CYCLE_TIME,
                         trajectory=tid, control_step=control_step)
        run = simulate(case, controller, controller.kernels)
        worst = np.maximum(worst, reversal_share(run.series["T_R"]))
    return worst


def probe_trajectories(cfg: ExoConfig) -> list[int]:
    """The training squats at the extremes of the family's shape: the deepest, and the
    largest and smallest ankle-to-knee ratio (the ankle's dorsiflexion: on the paper's
    gains read per step, the eight squats of ratio ≥ 0.37 were the ones in the limit cycle
    at 2 ms on every body and cycle time)."""
    fam = list(enumerate(squat_family(cfg.trajectories)[:cfg.trajectories.n_train]))
    picks = [max(fam, key=lambda f: f[1].knee_flexion_deg)[0],
             max(fam, key=lambda f: f[1].ankle_knee_ratio)[0],
             min(fam, key=lambda f: f[1].ankle_knee_ratio)[0]]
    return list(dict.fromkeys(picks))


def extreme_conditions(conditions, limit: int) -> list[tuple[float, float, float]]:
    """At most ``limit`` of the distinct ``(mass, height, control_step)`` conditions: all of
    them when few, else per control step the lightest, heaviest, shortest, tallest, and
    lowest and highest BMI body (the loop's growth is monotone in neither mass nor height
    alone, so both and their ratio are covered), largest steps first."""
    distinct = sorted(set(conditions))
    if len(distinct) <= limit:
        return distinct
    picked: list[tuple[float, float, float]] = []
    for h in sorted({c[2] for c in distinct}, reverse=True):
        group = [c for c in distinct if c[2] == h]
        for key in (lambda c: c[0], lambda c: c[1], lambda c: c[0] / c[1] ** 2):
            for c in (min(group, key=key), max(group, key=key)):
                if c not in picked:
                    picked.append(c)
    return sorted(picked[:limit])


def loop_warnings(cfg: ExoConfig, conditions, kernels: Kernels | None = None,
                  limit: int = 40) -> list[str]:
    """Pre-run check of the NMPC loop for every ``(mass, height, control_step)`` in
    ``conditions`` (for more than ``limit`` distinct ones, such as a sampled population,
    the extremes: :func:`extreme_conditions`): one line per condition whose linearised loop
    at standing grows faster than ``checks.max_loop_growth_rate``, or, where it does not,
    whose probe squats chatter (:func:`chatter_probe`, more than
    ``checks.max_reversing_moves_pct`` reversing moves at some joint); at most five lines,
    then a count.  About 0.6 s per condition."""
    ctl = NmpcController.from_config(cfg, kernels)
    limit_rate = cfg.checks.max_loop_growth_rate
    chatter_limit = cfg.checks.max_reversing_moves_pct
    checked = extreme_conditions(conditions, limit)
    flagged, chattering = [], []
    for mass, height, h in checked:
        case = make_case(cfg, mass=mass, height=height, cycle_time=1.0, trajectory=0,
                         control_step=h)
        chk = closed_loop_check(case, ctl, ctl.kernels)
        if chk.growth_rate > limit_rate:
            flagged.append((chk.growth_rate, mass, height, h, chk))
        elif chatter_limit is not None:
            rev = chatter_probe(cfg, ctl, mass, height, h)
            if rev.max() > chatter_limit:
                chattering.append((float(rev.max()), mass, height, h, rev))
    lines = []
    for rate, mass, height, h, chk in sorted(flagged, reverse=True)[:5]:
        lines.append(f"NMPC loop at {mass:g} kg / {height:g} m, {h * 1e3:g} ms step is unstable "
                     f"when linearised at standing: a {chk.frequency_hz:.1f} Hz mode grows "
                     f"e-fold every {1 / rate:.2g} s (ρ = {chk.spectral_radius:.4f}); expect "
                     f"ringing limited by nmpc.du_max, large tracking errors or divergence")
    for _, mass, height, h, rev in sorted(chattering, reverse=True)[:max(0, 5 - len(lines))]:
        lines.append(f"NMPC at {mass:g} kg / {height:g} m, {h * 1e3:g} ms step chatters: "
                     + " / ".join(f"{x:.0f}" for x in rev) + " % of its moves (ankle / knee / "
                     f"hip) reverse sign with |Δu| > {REVERSAL_MOVE:g} N·m on probe squats (a "
                     "limit cycle at the Nyquist frequency); lower nmpc.c1 and nmpc.c2 or raise "
                     "nmpc.r2")
    extra = len(flagged) + len(chattering) - len(lines)
    if extra > 0:
        lines.append(f"... and {extra} more of {len(checked)} conditions checked")
    if lines and len(checked) < len(set(conditions)):
        lines.append(f"(checked the {len(checked)} extreme of {len(set(conditions))} distinct "
                     "body and step conditions)")
    return lines
