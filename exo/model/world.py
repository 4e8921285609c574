"""The world as it is: a plant that differs from what the controllers know.

A config's ``world:`` (:class:`exo.config.schema.World`) describes, as fixed values or as
distributions, how the exoskeleton as built, the person as they are and the straps as worn
differ from the nominal model (model error), what the controllers read instead of the true
state (sensing), and what happens between a command and the torque on the joint
(actuation).  :func:`draw_world` turns it into one run's numbers (:class:`WorldDraw`),
seeded by the world's seed and the run's identity, so the same run draws the same world
and another run another one.  The simulator (:func:`exo.sim.simulator.simulate`) then

* integrates the *true* plant (:func:`exo.model.dynamics.build_world_step`: the drawn human and
  robot, the drawn straps, joint friction, the applied torque following the command
  through the torque loop's lag, in closed form within a step);
* hands the controllers what the sensors give (:class:`Sensors`: quantised angles, a
  velocity estimated from them, a filtered, noisy, biased T_int scaled by the lever-arm
  error) and the T_intd of the nominal human (Winter from the entered mass and height) at
  the sensed angles;
* applies each command through :class:`Actuator` (the loop delay, the torque limit, the
  lag);
* and scores tracking against the T_intd the controller was asked to deliver, with the
  assistance error (against the true person's −G_e(θ_R)) kept apart.

What a controller may know of the actuation, its nominal lag and delay, is
:class:`ActuatorModel` (used by the NMPC when ``nmpc.actuator_model`` is on).
"""

from __future__ import annotations

import hashlib
from collections import deque
from dataclasses import dataclass

import numpy as np

from exo.config.schema import Draw, World
from exo.model.chain import ChainParams


def _rng(seed: int, key: str) -> np.random.Generator:
    digest = hashlib.sha256(key.encode()).digest()
    return np.random.default_rng([seed, int.from_bytes(digest[:8], "little")])


def draw_value(d: Draw, rng: np.random.Generator) -> np.ndarray:
    """Three numbers from one canonical per-joint draw (exo.config.schema), joint by joint: fixed,
    U(lo, hi) or N(mean, sd) cut at ± 3 sd (a fixed entry uses no random number)."""
    out = np.empty(3)
    for j, (kind, *p) in enumerate(d):
        if kind == "fixed":
            out[j] = p[0]
        elif kind == "uniform":
            out[j] = rng.uniform(p[0], p[1])
        else:
            out[j] = np.clip(rng.normal(p[0], p[1]), p[0] - 3 * p[1], p[0] + 3 * p[1])
    return out


def nominal_value(d: Draw) -> np.ndarray:
    """What a controller takes a drawn value to be: the fixed value, or the distribution's
    mean, per joint."""
    return np.array([p[0] if kind in ("fixed", "normal") else 0.5 * (p[0] + p[1])
                     for kind, *p in d], float)


@dataclass(frozen=True)
class WorldDraw:
    """One run's world, drawn (:func:`draw_world`)."""

    human: ChainParams  # the person as they are
    robot: ChainParams  # the exoskeleton as built
    strap: np.ndarray  # (K_s, B_s) as worn, 6
    lever_factor: np.ndarray  # true lever arm / nominal, 3
    friction: np.ndarray  # (b 3, F_c 3, v_s 1), 7
    encoder_bits: int | None
    velocity: str
    velocity_cutoff_hz: float | None
    torque_noise: np.ndarray  # σ, N·m, 3
    torque_bias: np.ndarray  # N·m, 3
    torque_bandwidth_hz: float | None
    torque_limit: np.ndarray | None  # N·m, 3
    lag: np.ndarray  # τ per joint, s
    delay_steps: int
    noise_seed: int  # the sensors' noise stream

    def summary(self) -> dict:
        """The drawn numbers a run records (JSON-able)."""
        return {"human_mass": list(self.human.mass), "robot_mass": list(self.robot.mass),
                "strap": self.strap.tolist(), "lever_factor": self.lever_factor.tolist(),
                "friction": self.friction.tolist(), "torque_noise": self.torque_noise.tolist(),
                "torque_bias": self.torque_bias.tolist(), "lag": self.lag.tolist(),
                "delay_steps": self.delay_steps}


def _scaled_chain(p: ChainParams, mass: np.ndarray, com: np.ndarray,
                  inertia: np.ndarray) -> ChainParams:
    return ChainParams(tuple(np.asarray(p.mass) * mass), p.length,
                       tuple(np.asarray(p.com) * com), tuple(np.asarray(p.inertia) * inertia))


def draw_world(spec: World, key: str, human: ChainParams, robot: ChainParams,
               strap: np.ndarray) -> WorldDraw:
    """The world of the run named ``key`` (any string that identifies it: its body, cycle,
    trajectory, condition), from the nominal ``human`` (Winter), ``robot`` and ``strap``.

    Every field draws from its own stream, seeded by ``spec.seed``, ``key`` and the field's
    name: a run's world depends only on them and the distributions, and a field drawn alone
    (the sensitivity study: :func:`effect_alone`) takes the very values it takes with every
    other effect on.  A person's segment inertias follow their masses (the same radius of
    gyration); with ``keep_total_mass`` the segment masses are rescaled to the nominal
    total."""

    def draw(field: str) -> np.ndarray:
        section, name = field.split(".")
        return draw_value(getattr(getattr(spec, section), name), _rng(spec.seed, f"{key}|{field}"))

    t_robot = _scaled_chain(robot, draw("robot.mass_factor"), draw("robot.com_factor"),
                            draw("robot.inertia_factor"))
    fm = draw("human.mass_factor")
    if spec.human.keep_total_mass:
        m = np.asarray(human.mass)
        fm = fm * m.sum() / float(np.dot(fm, m))
    t_human = _scaled_chain(human, fm, draw("human.com_factor"), fm)
    k, b = draw("straps.stiffness_factor"), draw("straps.damping_factor")
    fric = np.concatenate([draw("robot.viscous_friction"), draw("robot.coulomb_friction"),
                           [spec.robot.friction_velocity]])
    se, ac = spec.sensing, spec.actuation
    return WorldDraw(
        human=t_human, robot=t_robot,
        strap=np.asarray(strap, float) * np.concatenate([k, b]),
        lever_factor=draw("straps.lever_arm_factor"),
        friction=fric, encoder_bits=se.encoder_bits, velocity=se.velocity,
        velocity_cutoff_hz=se.velocity_cutoff_hz, torque_noise=draw("sensing.torque_noise"),
        torque_bias=draw("sensing.torque_bias"), torque_bandwidth_hz=se.torque_bandwidth_hz,
        torque_limit=None if ac.torque_limit is None else np.asarray(ac.torque_limit, float),
        lag=draw("actuation.lag"), delay_steps=ac.delay_steps,
        noise_seed=int(_rng(spec.seed, f"{key}|noise").integers(2**62)))


def world_key(**identity) -> str:
    """A run's identity as the key of its world draw: its sorted fields, floats rounded to
    1e-9 (so a body computed as BMI · h² and the same body typed in draw the same world)."""
    parts = []
    for name in sorted(identity):
        v = identity[name]
        parts.append(f"{name}={round(v, 9) if isinstance(v, float) else v}")
    return ";".join(parts)


def first_order_gain(cutoff_hz: float | None, step: float) -> float:
    """The discrete first-order filter's update gain ``a`` in ``y += a (x − y)``: the
    exact sampling of a continuous filter of that cutoff (1: no filter)."""
    return 1.0 if cutoff_hz is None else float(1.0 - np.exp(-2 * np.pi * cutoff_hz * step))


class Sensors:
    """What the controllers read of one run's robot, sample by sample.

    * θ_R: rounded to the encoder's step ``2π / 2^bits`` (exact when bits is None);
    * θ̇_R: exact, or ``(θ_s(k) − θ_s(k−1)) / h`` through the first-order filter of
      ``velocity_cutoff_hz``;
    * T_int: the true torque over the lever-arm factor (the cuff's force read with the
      nominal arm), through the sensor's first-order bandwidth, plus its bias and white
      noise of σ ``torque_noise`` (its own seeded stream).
    """

    def __init__(self, w: WorldDraw, step: float):
        self.w = w
        self.step = step
        self.quantum = None if w.encoder_bits is None else 2 * np.pi / 2.0 ** w.encoder_bits
        self.a_vel = first_order_gain(w.velocity_cutoff_hz, step)
        self.a_torque = first_order_gain(w.torque_bandwidth_hz, step)
        self.noisy = bool(np.any(w.torque_noise > 0))
        self.reset(np.zeros(3), np.zeros(3))

    def quantize(self, theta: np.ndarray) -> np.ndarray:
        """The nearest encoder count (``floor(θ/q + ½) q``, as the compiled sensors)."""
        q = self.quantum
        return np.array(theta, float) if q is None else q * np.floor(np.asarray(theta) / q + 0.5)

    def noise(self, n: int) -> np.ndarray | None:
        """The noise of ``n`` samples from a fresh stream, (n, 3), as :meth:`read` draws it
        sample by sample (None: no noise)."""
        if not self.noisy:
            return None
        return self.w.torque_noise * np.random.default_rng(self.w.noise_seed).standard_normal((n, 3))

    def reset(self, theta: np.ndarray, tint: np.ndarray) -> None:
        """At rest at ``theta`` with ``tint`` felt for long (the filters settled)."""
        self.rng = np.random.default_rng(self.w.noise_seed)
        self.prev = self.quantize(theta)
        self.vel = np.zeros(3)
        self.torque = np.asarray(tint, float) / self.w.lever_factor

    def read(self, theta, dtheta, tint) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sensed ``(θ_R, θ̇_R, T_int)`` for the true ones."""
        th = self.quantize(theta)
        if self.w.velocity == "exact":
            vel = np.array(dtheta, float)
        else:
            raw = (th - self.prev) / self.step
            self.vel += self.a_vel * (raw - self.vel)
            vel = self.vel.copy()
        self.prev = th
        self.torque += self.a_torque * (np.asarray(tint) / self.w.lever_factor - self.torque)
        t = self.torque + self.w.torque_bias
        if self.noisy:
            t = t + self.w.torque_noise * self.rng.standard_normal(3)
        return th, vel, t


def lag_coefficients(lag: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e, β)`` of a first-order torque lag τ over one step ``h`` under a held command
    ``c``: the torque at the step's end is ``c + (T₀ − c) e`` with ``e = exp(−h/τ)``, its
    mean over the step ``c + (T₀ − c) β`` with ``β = (τ/h)(1 − e)``; both 0 where τ = 0."""
    lag = np.asarray(lag, float)
    pos = lag > 0
    e = np.where(pos, np.exp(-step / np.where(pos, lag, 1.0)), 0.0)
    beta = np.where(pos, np.where(pos, lag, 0.0) / step * (1 - e), 0.0)
    return e, beta


class Actuator:
    """The plant's side of a command: held ``delay_steps`` steps, clipped to the torque
    limit, then followed by the applied torque through the lag, which the world kernel
    integrates in closed form within each plant call."""

    def __init__(self, w: WorldDraw, applied: np.ndarray | None = None):
        """``applied``: the buffer that holds the torque on the joints (the world kernel's
        ``ta0``, which the loop updates in place from its ``ta_next``); its own else."""
        self.w = w
        lag = np.asarray(w.lag, float)
        self.lagged = lag > 0
        self.free = ~self.lagged if not self.lagged.all() else None  # joints with no lag
        self.rate = np.where(self.lagged, 1.0 / np.where(self.lagged, lag, 1.0), 0.0)
        self.applied = np.zeros(3) if applied is None else applied
        self.reset()

    def reset(self) -> None:
        self.queue = deque(np.zeros(3) for _ in range(self.w.delay_steps))
        self.applied[:] = 0.0  # the torque on the joints now

    def command(self, u: np.ndarray) -> np.ndarray:
        """The command the torque loop follows over this step, for ``u`` sent now."""
        if self.queue:
            self.queue.append(np.array(u, float))
            c = self.queue.popleft()
        else:
            c = np.array(u, float)
        if self.w.torque_limit is not None:
            c = np.clip(c, -self.w.torque_limit, self.w.torque_limit)
        if self.free is not None:  # joints without a lag follow at once
            self.applied[self.free] = c[self.free]
        return c

    def advance(self, c: np.ndarray, dt: float) -> None:
        """The applied torque after ``dt`` under the command ``c`` (the closed form the
        world kernel's ``ta_next`` evaluates)."""
        self.applied[:] = c + (self.applied - c) * np.exp(-self.rate * dt)


class ActuatorModel:
    """What a controller knows of the actuation: the nominal lag and delay, fed with the
    commands it sent.  At each step (:meth:`advance`, given the command sent at the last
    one) it gives the mean torque the joints got over the last step (the disturbance
    estimate's input), the commands still in the delay line, and the applied torque at
    the step the next command will start at (:meth:`predict_applied`)."""

    def __init__(self, e: np.ndarray, beta: np.ndarray, delay: int,
                 limit: np.ndarray | None = None):
        """``(e, β)``: the lag's coefficients at the control step (:func:`lag_coefficients`)."""
        self.delay = delay
        self.limit = None if limit is None else np.asarray(limit, float)
        self.e, self.beta = np.asarray(e, float), np.asarray(beta, float)
        self.reset()

    def reset(self, last: np.ndarray | None = None) -> None:
        """A run's start (nothing sent), or, with ``last``, a resync after steps this model
        did not see: every command in the line and the applied torque are ``last``."""
        v = np.zeros(3) if last is None else np.array(last, float)
        self.line = deque((v.copy() for _ in range(self.delay + 1)), maxlen=self.delay + 1)
        self.applied = v.copy()

    def _clip(self, c: np.ndarray) -> np.ndarray:
        return c if self.limit is None else np.clip(c, -self.limit, self.limit)

    def advance(self, sent: np.ndarray) -> np.ndarray:
        """One step on: ``sent`` was the last step's command; returns the mean torque
        applied over the last step."""
        self.line.append(np.array(sent, float))
        c = self._clip(self.line[0])
        mean = c + (self.applied - c) * self.beta
        self.applied = c + (self.applied - c) * self.e
        return mean

    def pending(self) -> list[np.ndarray]:
        """The commands the joints will follow over the next ``delay`` steps (sent, not
        yet applied), in order."""
        return [self._clip(c) for c in list(self.line)[1:]]

    def through_delay(self) -> tuple[list[np.ndarray], np.ndarray]:
        """The mean applied torque over each of the next ``delay`` steps, and the applied
        torque at their end (where the next command takes over)."""
        ta, means = self.applied.copy(), []
        for c in self.pending():
            means.append(c + (ta - c) * self.beta)
            ta = c + (ta - c) * self.e
        return means, ta



SETTINGS: dict[str, tuple[str, ...]] = {
    "joint friction": ("robot.friction_velocity",),
    "human model": ("human.keep_total_mass",),
}
"""Fields that shape an effect without being one (kept with it when it is drawn alone)."""

EFFECTS: dict[str, tuple[str, ...]] = {
    "robot model": ("robot.mass_factor", "robot.com_factor", "robot.inertia_factor"),
    "joint friction": ("robot.viscous_friction", "robot.coulomb_friction"),
    "human model": ("human.mass_factor", "human.com_factor"),
    "straps": ("straps.stiffness_factor", "straps.damping_factor", "straps.lever_arm_factor"),
    "encoders": ("sensing.encoder_bits", "sensing.velocity", "sensing.velocity_cutoff_hz"),
    "torque sensor": ("sensing.torque_noise", "sensing.torque_bias", "sensing.torque_bandwidth_hz"),
    "torque limit": ("actuation.torque_limit",),
    "actuator lag": ("actuation.lag",),
    "loop delay": ("actuation.delay_steps",),
}
"""The world's effects, each a group of fields that one cause sets (for the sensitivity
study: each effect alone at its size in a config's world)."""


def effect_alone(world: World, effect: str) -> World:
    """``world`` with every field outside ``effect`` (:data:`EFFECTS`) at its ideal default."""
    ideal = World(seed=world.seed, study=world.study)
    fields = (*EFFECTS[effect], *SETTINGS.get(effect, ()))
    parts = {}
    for section in ("robot", "human", "straps", "sensing", "actuation"):
        keep = {f.split(".")[1] for f in fields if f.startswith(section + ".")}
        base = getattr(ideal, section)
        if keep:
            base = base.model_copy(update={k: getattr(getattr(world, section), k) for k in keep})
        parts[section] = base
    return ideal.model_copy(update=parts)


def active_effects(world: World) -> list[str]:
    """The effects this world has (those of :data:`EFFECTS` not at their ideal default)."""
    ideal = World()
    out = []
    for name, fields in EFFECTS.items():
        for f in fields:
            sec, key = f.split(".")
            if getattr(getattr(world, sec), key) != getattr(getattr(ideal, sec), key):
                out.append(name)
                break
    return out
