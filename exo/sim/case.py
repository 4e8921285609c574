"""One closed-loop case resolved to numbers (:class:`SimCase`): the person and the robot
(Winter's segments scaled to the body, or a calibrated person), the straps, the brain's
gains, the reference squat (a family's or a recording's), the disturbance, the world drawn
for the run and the plant's substep from its fastest mode.  :func:`make_case` builds one
from a config and a body; :func:`configured_case` from the config's ``simulate:`` section."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from exo.config.schema import Case, ExoConfig
from exo.core.errors import ExoError
from exo.model.calibration import assisted_person, check_draw, read_person
from exo.model.chain import ChainParams, slender_robot, winter_human
from exo.model.dynamics import N_DIST
from exo.model.plant_modes import PlantModes, integration_substep, plant_calls_for, plant_modes
from exo.model.world import WorldDraw, draw_world, world_key
from exo.motion.recorded import recorded_trajectory, reference_label
from exo.motion.trajectories import SquatTrajectory, reference


@dataclass(frozen=True)
class SimCase:
    """One closed-loop case, fully resolved to numbers."""

    human: ChainParams
    robot: ChainParams
    trajectory: SquatTrajectory  # or a RecordedTrajectory: evaluate, key_postures, cycle_time
    duration: float
    control_step: float
    substeps: int  # RK4 substeps per plant call (compiled structure)
    plant_calls: int  # plant calls per control step (from the plant's fastest mode)
    strap: np.ndarray  # (K_s, B_s), 6
    lever_arm: np.ndarray  # 3
    brain: np.ndarray  # (K_p, K_d), 6
    sensing_delay: float  # τ_s of the human's felt interaction torque, s
    dist: np.ndarray  # N_DIST × (a, ω, φ)
    lower: np.ndarray  # joint limits, rad
    upper: np.ndarray
    robot_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad at t = 0
    fastest_mode: float = float("nan")  # max |λ| of the linearised plant, 1/s
    body: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))  # (mass kg, height m)
    world: WorldDraw | None = None  # the plant as it is (exo.model.world); None: the ideal world
    assisted: ChainParams | None = None  # a calibrated person (exo.model.calibration); None: human
    sensor_gain: np.ndarray | None = None  # the calibration's cuff gains (knee, hip vs ankle)

    @property
    def model_human(self) -> ChainParams:
        """The person the controllers assist: T_intd = −G_e of it (a calibrated person, or
        the table's)."""
        return self.human if self.assisted is None else self.assisted

    @property
    def n_steps(self) -> int:
        return round(self.duration / self.control_step)

    @property
    def substep(self) -> float:
        """The RK4 substep, s."""
        return self.control_step / (self.plant_calls * self.substeps)


def case_plant_modes(cfg: ExoConfig, human: ChainParams, robot: ChainParams,
                     trajectory: SquatTrajectory) -> PlantModes:
    """The plant's modes at standing and at the squat's deepest posture."""
    s = cfg.straps
    th = trajectory.key_postures()
    return plant_modes(human.vector(), robot.vector(), np.array([*s.stiffness, *s.damping]),
                       np.array([*cfg.human.brain.kp, *cfg.human.brain.kd]),
                       cfg.human.sensing_delay, th)


def make_case(cfg: ExoConfig, *, mass: float, height: float, cycle_time: float,
              trajectory: int, control_step: float, disturbance: bool = False,
              n_cycles: int = 1, disturbance_scale: float = 1.0,
              disturbance_phase: float = 0.0, world_tag: str = "",
              recorded: str | None = None) -> SimCase:
    """Resolve a case from the config and the case's own parameters
    (``disturbance_phase``, rad, is added to every term's phase).

    ``recorded`` (``FILE`` or ``FILE:CYCLE``) replaces the synthetic ``trajectory``
    with a recorded squat (:mod:`exo.motion.recorded`, resampled at the control step) whose own
    duration replaces ``n_cycles × cycle_time``.

    With a ``world:`` in the config, the case draws its world (:func:`exo.model.world.draw_world`)
    from the case's parameters and ``world_tag`` (what else tells two runs apart: a
    rollout's seed), so the same run always meets the same world.  ``human``, ``robot``
    and ``strap`` stay the nominal ones every controller uses.

    The integration step comes from the plant itself: ``simulation.stability_margin``
    times the largest stable RK4 step of its fastest mode, at most
    ``simulation.max_substep`` (:mod:`exo.evaluate.stability`).
    """
    human = winter_human(mass, height)
    lengths = cfg.robot.lengths or human.length
    robot = slender_robot(tuple(cfg.robot.masses), tuple(lengths), tuple(cfg.robot.com_fraction))
    dist = np.zeros(3 * N_DIST)
    if disturbance:
        for i, term in enumerate(cfg.disturbance.terms):
            dist[3 * i:3 * i + 3] = (disturbance_scale * term.amplitude, term.frequency,
                                     term.phase + disturbance_phase)
    s, sim = cfg.straps, cfg.simulation
    h = control_step
    if recorded is not None:
        ref = recorded_trajectory(recorded, cfg.motion, height=height, step=h,
                                  lower_deg=sim.joint_lower_deg, upper_deg=sim.joint_upper_deg)
        duration = ref.cycle_time
        world_tag = f"{world_tag} {reference_label(recorded)}".strip()
    else:
        ref = reference(cfg.trajectories, trajectory, cycle_time)
        duration = n_cycles * cycle_time
    modes = case_plant_modes(cfg, human, robot, ref)
    substep = integration_substep(modes, sim.stability_margin, sim.max_substep)
    strap = np.array([*s.stiffness, *s.damping], float)
    world = None
    if cfg.world is not None:
        key = world_key(mass=float(mass), height=float(height), cycle_time=float(cycle_time),
                        trajectory=int(trajectory), control_step=float(h),
                        disturbance=bool(disturbance), n_cycles=int(n_cycles),
                        disturbance_scale=float(disturbance_scale),
                        disturbance_phase=float(disturbance_phase), tag=world_tag)
        world = draw_world(cfg.world, key, human, robot, strap)
        # the true plant's own modes set the integration step (a stiffer strap, a lighter link)
        # joint friction linearised at rest (b + F_c / v_s) damps the robot like a strap
        # damper to the ground: counted with the straps' damping, an upper bound on its mode
        f = world.friction
        damped = world.strap + np.concatenate([np.zeros(3), f[0:3] + f[3:6] / f[6]])
        true_modes = plant_modes(world.human.vector(), world.robot.vector(), damped,
                                 np.array([*cfg.human.brain.kp, *cfg.human.brain.kd]),
                                 cfg.human.sensing_delay,
                                 ref.key_postures())
        if true_modes.fastest > modes.fastest:
            modes = true_modes
            substep = integration_substep(modes, sim.stability_margin, sim.max_substep)
    return SimCase(
        human=human, robot=robot,
        trajectory=ref,
        duration=duration,
        control_step=h,
        substeps=sim.substeps,
        plant_calls=plant_calls_for(h, sim.substeps, substep),
        strap=strap,
        lever_arm=np.array(s.lever_arm, float),
        brain=np.array([*cfg.human.brain.kp, *cfg.human.brain.kd], float),
        sensing_delay=cfg.human.sensing_delay,
        dist=dist,
        lower=np.radians(sim.joint_lower_deg),
        upper=np.radians(sim.joint_upper_deg),
        fastest_mode=modes.fastest,
        body=np.array([mass, height], float),
        world=world,
    )


def configured_case(cfg: ExoConfig, c: Case) -> SimCase:
    """The simulator case of a ``simulate:``-style case (``exo simulate`` and every
    certificate run, so that a run's reproduce command is the very same case)."""
    case = make_case(cfg, mass=c.body.mass, height=c.body.height, cycle_time=c.cycle_time,
                     trajectory=c.trajectory, control_step=c.control_step,
                     disturbance=c.disturbance, n_cycles=c.n_cycles,
                     disturbance_scale=c.disturbance_scale,
                     disturbance_phase=c.disturbance_phase, world_tag=c.world_tag,
                     recorded=c.reference)
    if any(c.initial_offset_deg):
        case = replace(case, robot_offset=np.radians(np.asarray(c.initial_offset_deg, float)))
    if c.person is not None:
        case = with_person(case, c.person)
    return case


def with_person(case: SimCase, path: str) -> SimCase:
    """``case`` assisting the calibrated person of a person file (``exo calibrate``), its
    cuff gains applied to the sensor; in the ideal world, whose person is the table's,
    refused in one line."""
    data = read_person(path)
    if case.world is None:
        raise ExoError("person: a calibrated person needs a world: section (in the "
                       "ideal world the person is the table's, exactly)", argument="person")
    person = assisted_person(data, case.human, tuple(case.body))
    check_draw(data, case.world)
    gain = np.asarray(data.get("sensor_gain") or [1.0, 1.0, 1.0], float)
    return replace(case, assisted=person, sensor_gain=gain)
