"""The configuration schema: every field with its unit, its bounds and what it means.

Strict pydantic models (unknown keys rejected, no inf/nan); the defaults are only what a
field means when a file leaves it out: every number of SPEC.md lives in
``configs/paper.yaml``.  Loading, overrides and error wording are :mod:`exo.pipeline.load`'s,
relations between fields :mod:`exo.pipeline.consistency`'s, cache keys :mod:`exo.config.cache_keys`'.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, create_model

from exo.config import registry
from exo.config.names import CONTROLLERS, EVALUATED, INPUT_SETS, LEARNED
from exo.config.section import NonNegFloat, NonNegVec3, PosFloat, PosVec3, Range, Vec3
from exo.config.section import Strict as _Strict


class Body(_Strict):
    """A human body."""

    mass: Annotated[float, Field(gt=20, le=250)] = 75.0
    """Total body mass, kg."""
    height: Annotated[float, Field(gt=1.0, le=2.5)] = 1.75
    """Standing height, m."""


class Brain(_Strict):
    """The human's feedback-linearising 'brain' (SPEC §4)."""

    kp: PosVec3 = (400.0, 400.0, 400.0)
    """Position gains of the error dynamics ë + Kd ė + Kp e = 0, 1/s²."""
    kd: PosVec3 = (40.0, 40.0, 40.0)
    """Velocity gains, 1/s."""


class Human(_Strict):
    brain: Brain = Brain()
    sensing_delay: Annotated[float, Field(gt=0, le=0.2)] = 0.002
    """Time constant τ_s of the human's sensing of the interaction torque, s: the brain
    compensates T̂_int with dT̂/dt = (T_int − T̂) / τ_s (a first-order lag, so the plant
    stays an ODE and does not change when the integration step does)."""


class Robot(_Strict):
    """Exoskeleton links as slender rods (SPEC §3)."""

    masses: PosVec3 = (2.5, 3.5, 5.0)
    """Link masses shank, thigh, upper body, kg."""
    com_fraction: tuple[
        Annotated[float, Field(gt=0, lt=1)],
        Annotated[float, Field(gt=0, lt=1)],
        Annotated[float, Field(gt=0, lt=1)],
    ] = (0.5, 0.5, 0.5)
    """COM position from the lower joint, fraction of the link length."""
    lengths: PosVec3 | None = None
    """Link lengths, m; null aligns them with the human's links."""


class Straps(_Strict):
    """Human–robot straps as joint-space spring–dampers (SPEC §4)."""

    stiffness: PosVec3 = (1000.0, 1000.0, 1000.0)
    """K_s per joint, N·m/rad."""
    damping: NonNegVec3 = (200.0, 100.0, 100.0)
    """B_s per joint, N·m·s/rad."""
    lever_arm: PosVec3 = (0.5, 0.4, 0.4)
    """Torque arm r per joint converting torque to strap force F = T / r, m."""


JointName = Literal["ankle", "knee", "hip"]
ObservedSignal = Literal["ankle_angle", "knee_angle", "hip_angle",
                         "ankle_velocity", "knee_velocity", "hip_velocity"]


class DisturbanceObserver(_Strict):
    """Offset-free NMPC (Pannocchia & Rawlings 2003): an input-disturbance estimate d̂ on
    the robot's joints, from the one-step prediction error of the NMPC's own robot model,
    added to T_int in the prediction (exo.nmpc.problem.build_nmpc_observer)."""

    bandwidth_hz: PosFloat = 5.0
    """The estimate's bandwidth: per control step h it moves by ℓ = 1 − exp(−2π f h) of
    the error its model explains (the same time constant, 1/(2π f), at every step), Hz."""
    joints: tuple[JointName, ...] = ("ankle", "knee", "hip")
    """The joints that carry a disturbance state (the others' d̂ stays 0)."""
    outputs: tuple[ObservedSignal, ...] = ("ankle_velocity", "knee_velocity", "hip_velocity")
    """The measured signals whose one-step prediction error updates d̂; they must see
    every estimated joint's disturbance (the detectability check, before any run)."""
    limit: PosFloat | None = 50.0
    """|d̂| bound per joint, N·m (null: none): a fall or a collision is not a disturbance
    the prediction should trust."""


class Nmpc(_Strict):
    """The NMPC expert (SPEC §5)."""

    prediction_horizon: Annotated[int, Field(ge=1, le=50)] = 3
    """P, control steps."""
    control_horizon: Annotated[int, Field(ge=1, le=50)] = 3
    """M ≤ P, control steps; inputs after move M are held."""
    r1_diag: tuple[NonNegFloat, NonNegFloat, NonNegFloat, NonNegFloat, NonNegFloat, NonNegFloat] = (
        1.0, 1.0, 1.0, 0.05, 0.05, 0.05,
    )
    """diag of one block of R1 = I_P ⊗ diag(r1_diag) on (θ, θ̇) errors."""
    r2: NonNegFloat = 1e-5
    """R2 = r2 · I on Δu, 1/(N·m)², at the control step ``reference_step``."""
    reference_step: PosFloat | None = 0.002
    """The control step at which ``r2`` holds, s: at a step h the NMPC uses
    r2 · h / reference_step, which keeps the loop's per-step gain, and with it the margin
    to the move-reversing limit cycle at the Nyquist frequency, the same at 2, 4 and 8 ms
    (docs/SPEC.md, "One expert at every control step").  null: r2 as given at every step
    (the paper read literally: the loop chatters at 4 and 8 ms)."""
    du_max: PosFloat = 5.0
    """Bound on |Δu| per step and joint, N·m."""
    c1: NonNegVec3 = (0.04, 0.04, 0.08)
    """C1 diagonal of Eq. 8, rad/N (0.8 × the paper's: docs/SPEC.md)."""
    c2: NonNegVec3 = (0.008, 0.008, 0.024)
    """C2 diagonal of Eq. 9, rad/(s·N)."""
    cost_scale: PosFloat = 1e5
    """Factor on the whole cost (optimum unchanged; keeps solver tolerances meaningful)."""
    max_iter: Annotated[int, Field(ge=1, le=200)] = 20
    """SQP iteration cap; reaching it is flagged per solve."""
    tol: PosFloat = 1e-10
    """SQP stops when the step's largest |Δu| change is below this, N·m."""
    disturbance_observer: DisturbanceObserver | None = None
    """Offset-free NMPC; null: off (the NMPC of the paper, bit for bit)."""
    actuator_model: Literal["none", "delay", "lag+delay"] = "lag+delay"
    """What the NMPC predicts of world.actuation, at its nominal values: ``lag+delay``: the
    applied torque as a lagged state, and the state carried over the delay with the
    torques already sent; ``delay``: the carry alone; ``none``: as if neither were there.
    Nothing changes in the ideal world."""
    solver: Literal["auto", "compiled", "interpreted"] = "auto"
    """'compiled': generated C (needs a C compiler); 'interpreted': CasADi + SciPy;
    'auto': compiled when a compiler is found, else interpreted with a warning."""


class Hybrid(_Strict):
    """Hybrid NMPC-DNN-PI (Eq. 10)."""

    kp: NonNegFloat = 0.2
    """K_P on F_int − F_intd, N·m/N."""
    ki: NonNegFloat = 0.13
    """K_I on the running sum of F_int − F_intd over control steps, N·m/N, at the control
    step ``reference_step``."""
    reference_step: PosFloat | None = 0.002
    """The step at which ``ki`` holds, s: at a step h the sum is weighted by
    ki · h / reference_step, the same integral gain per second at every step (DAgger's
    rollouts run the hybrid at 2, 4 and 8 ms).  null: ki per step at every step (Eq. 10
    as written)."""
    anti_windup: bool = False
    """Clamp the integral sum (off reproduces Eq. 10 exactly)."""
    integral_limit: PosFloat | None = None
    """|K_I Σ| bound per joint when anti_windup is on, N·m."""
    output_limit: PosFloat | None = None
    """|T_R| saturation per joint, N·m; null for none."""
    rate_limit: PosFloat | None = None
    """|T_R(k) − T_R(k−1)| bound per joint and control step, N·m, for every controller
    without the NMPC's own move bound (NMPC-DNN, hybrid, NMPC + PI, PI alone): the expert
    never moves T_R by more than nmpc.du_max per step, a static network cannot know that.
    null: none (Eq. 10 exactly)."""


class DisturbanceTerm(_Strict):
    amplitude: float
    """N·m."""
    frequency: NonNegFloat
    """Angular frequency ω, rad/s."""
    phase: float = 0.0
    """rad."""


class Disturbance(_Strict):
    """d(t) = Σ a sin(ω t + φ) on every robot joint (SPEC §6)."""

    terms: Annotated[list[DisturbanceTerm], Field(max_length=4)] = [
        DisturbanceTerm(amplitude=5.0, frequency=1.0, phase=0.0),
        DisturbanceTerm(amplitude=0.2, frequency=1000.0, phase=1.5707963267948966),
    ]


class Simulation(_Strict):
    """Closed-loop simulation (SPEC §6)."""

    substeps: Annotated[int, Field(ge=1, le=64)] = 4
    """RK4 plant substeps per call of the compiled plant step (a structure number)."""
    max_substep: Annotated[float, Field(gt=0, le=0.01)] = 0.0005
    """Longest RK4 substep, s, whatever the body (resolves the disturbance's 1000 rad/s
    term: ω Δt ≤ 0.5)."""
    stability_margin: Annotated[float, Field(gt=0, le=1)] = 0.5
    """Per case the substep is at most this fraction of the largest stable RK4 step of
    the plant's fastest mode (exo.evaluate.stability); a control step takes as many plant calls
    as that needs."""
    joint_lower_deg: Vec3 = (10.0, -30.0, -180.0)
    """Joint limits (θ1, θ2, θ3) below which a run counts as diverged, degrees."""
    joint_upper_deg: Vec3 = (130.0, 165.0, 45.0)
    """Joint limits above which a run counts as diverged, degrees."""


class Plausibility(_Strict):
    """What a drawn squat must satisfy to enter the family (exo.motion.trajectories)."""

    max_hip_argument: Annotated[float, Field(gt=0, le=1)] = 0.95
    """|argument| of the hip's arcsine solution stays below this along the path (1 is the
    edge of reach, where the hip angle's derivatives blow up)."""
    hip_min_deg: float = -160.0
    """Lowest hip angle θ3 a person takes (trunk flexion), degrees."""
    hip_max_deg: float = 10.0
    """Highest hip angle θ3 (trunk extension), degrees."""


class Trajectories(_Strict):
    """The synthetic squat family (SPEC §7); angles in degrees, times as cycle fractions."""

    seed: int = 2025
    n_train: Annotated[int, Field(ge=1)] = 25
    n_eval: Annotated[int, Field(ge=1)] = 5
    knee_flexion_deg: Range = (60.0, 125.0)
    """Peak knee flexion θ2."""
    ankle_knee_ratio: Range = (0.25, 0.45)
    """Peak ankle dorsiflexion (90° − θ1) over peak knee flexion."""
    com_offset: Range = (0.0, 0.03)
    """Whole-body COM ahead of the ankle at the bottom, fraction of height."""
    family: Literal["over_ankle", "leaning"] = "over_ankle"
    """How the COM moves: ``over_ankle`` from over the ankle standing to ``com_offset`` at
    the bottom (the family of every figure before it); ``leaning`` from
    ``standing_com_offset`` standing (the trunk leaning forward, as people stand) to
    ``com_offset`` (docs/SPEC.md §7)."""
    standing_com_offset: Range = (0.0, 0.0)
    """COM ahead of the ankle standing, fraction of height (``leaning`` only)."""
    descent_fraction: Range = (0.35, 0.5)
    """Share of the moving part of the cycle spent going down."""
    hold_fraction: Range = (0.0, 0.15)
    """Pause at the bottom, fraction of the cycle."""
    stand_fraction: Annotated[float, Field(ge=0, lt=0.5)] = 0.1
    """Pause standing at the start of each cycle, fraction of the cycle."""
    foot_support: Range = (-0.03, 0.10)
    """Heel and toe positions relative to the ankle, fraction of height; the COM stays between."""
    plausibility: Plausibility = Plausibility()


class MapEntry(_Strict):
    """One exo quantity from one column of a motion file: ``sign × value + offset_deg``."""

    column: str
    """The column's name; ``{side}`` stands for ``r`` or ``l`` (``motion.side``)."""
    sign: Literal[-1, 1] = 1
    offset_deg: float = 0.0


class CoordinateMap(_Strict):
    """Where a model keeps the angles exo needs (every one in degrees once read):
    dorsiflexion, knee and hip flexion positive; the pelvis tilt and lumbar extension
    positive backwards (OpenSim's sense)."""

    ankle_dorsiflexion: MapEntry
    knee_flexion: MapEntry
    hip_flexion: MapEntry
    pelvis_tilt: MapEntry | None = None
    """null: the trunk relative to the thigh (lumbar − hip flexion) instead of absolute."""
    lumbar_extension: MapEntry | None = None
    """null or absent from a file: the trunk is the pelvis."""


class Motion(_Strict):
    """How recorded motion is read (``exo motion``, ``--reference``, ``*.recorded``)."""

    model: Literal["auto", "gait2392", "gait2354", "rajagopal", "lai_uhlrich", "custom"] = "auto"
    """The coordinate names and signs (auto: gait2392 if knee_angle is negative in flexion,
    else Rajagopal; the choice is printed); custom: ``coordinates``."""
    coordinates: CoordinateMap | None = None
    """A user mapping, with ``model: custom``."""
    side: Literal["r", "l", "mean"] = "r"
    units: Literal["deg", "rad"] | None = None
    """The angles' units when the file does not say (inDegrees, [deg] names); null: required there."""
    cutoff_hz: PosFloat | None = 6.0
    """Zero-lag Butterworth low-pass cutoff, Hz (Winter's usual 6 Hz); null: no filter."""
    filter_order: Annotated[int, Field(ge=1, le=8)] = 2
    """Order of the design run forwards and backwards (2: Winter's 4th-order zero-lag filter)."""
    min_rate_hz: PosFloat = 50.0
    max_gap_s: NonNegFloat = 0.1
    """Gaps of missing values up to this long are interpolated (with a note), longer ones refused."""
    min_depth_deg: PosFloat = 20.0
    """A squat cycle is a knee-flexion peak at least this far above the standing knee."""
    max_foot_tilt_deg: PosFloat = 10.0
    """A note when the foot (pelvis + hip − knee + ankle) tilts more than this from its first pose."""
    export_model: Literal["gait2392", "gait2354", "rajagopal", "lai_uhlrich"] = "rajagopal"
    """The coordinate names of every ``.mot`` exo writes."""


class Recorded(_Strict):
    """A recorded squat: a motion file, one of its cycles or all of them, the subject's body."""

    file: str
    """Path of a .mot, .sto or .csv: relative to the folder of the config file that names it
    (on the command line, ``--set``: to the working directory)."""
    cycle: Annotated[int, Field(ge=1)] | None = None
    """A cycle (1-based, as ``exo motion show FILE`` numbers them); null: the whole file."""
    body: Body
    """The subject's mass and height."""


class Case(_Strict):
    """One closed-loop case (``exo simulate``)."""

    body: Body = Body(mass=75.0, height=1.70)
    cycle_time: Annotated[float, Field(gt=0.2, le=20)] = 3.0
    """Squat cycle time, s."""
    n_cycles: Annotated[int, Field(ge=1, le=100)] = 1
    trajectory: Annotated[int, Field(ge=0)] = 0
    """Trajectory id: 0..n_train−1 are training ones, n_train.. held out."""
    control_step: Annotated[float, Field(gt=0, le=0.05)] = 0.002
    """Zero-order-hold control step, s (``exo simulate`` and ``exo bench``)."""
    disturbance: bool = False
    disturbance_scale: NonNegFloat = 1.0
    """Factor on every disturbance amplitude (when ``disturbance`` is on)."""
    disturbance_phase: float = 0.0
    """Added to every disturbance term's phase, rad."""
    initial_offset_deg: Vec3 = (0.0, 0.0, 0.0)
    """The exoskeleton's joint angles at t = 0 minus the human's, degrees."""
    world_tag: str = ""
    """With a ``world:``, what tells this run's draw of the world apart from another case
    with the same parameters (a rollout's ``seed N``, a certificate run's tag)."""
    controller: Literal[("none", *CONTROLLERS)] = "nmpc"
    """A controller by name, or ``none``: the human alone.  The learned ones use this
    config's trained model (or ``exo simulate --model``)."""
    reference: str | None = None
    """A recorded squat, ``FILE`` or ``FILE:CYCLE`` (a path as in ``Recorded.file``), instead
    of ``trajectory`` (its own duration replaces ``cycle_time`` × ``n_cycles``); null: the
    synthetic family."""
    person: str | None = None
    """A person file of ``exo calibrate`` (``person.json``): the controllers' T_intd from the
    calibrated person instead of the table's, in a world; null: the table's."""


class Sampling(_Strict):
    """Rollout conditions drawn over the adult population instead of a grid:
    height, BMI, cycle time, disturbance amplitude and phase from one seeded Latin
    hypercube; per run, a seeded draw decides whether the disturbance is on, which
    trajectory (of ``dataset.trajectories``) and which control step (of
    ``dataset.control_steps``) it takes."""

    runs: Annotated[int, Field(ge=1)] = 100
    """Rollouts."""
    seed: int = 0
    heights: Range = (1.45, 2.00)
    """Body heights, m (uniform in the hypercube)."""
    bmi: Range = (18.0, 35.0)
    """Body mass indices, kg/m² (mass = BMI · height²)."""
    cycle_times: Range = (1.25, 6.0)
    """Squat cycle times, s."""
    cycle_time_scale: Literal["linear", "log"] = "linear"
    """How cycle times fill their range: 'linear' uniformly; 'log' with density ∝ 1/T, so
    that every cycle time gets about as many samples (a run's samples grow with T) and fast
    squats are not outnumbered five to one by slow ones."""
    disturbance_share: Annotated[float, Field(ge=0, le=1)] = 0.5
    """Share of runs with the disturbance on."""
    disturbance_scales: Range = (0.0, 3.0)
    """Factor on every disturbance amplitude, on the runs that have it."""


class Dataset(_Strict):
    """The training-data grid (SPEC §7), or population sampling (``sampling``)."""

    trajectories: list[Annotated[int, Field(ge=0)]] | None = None
    """Trajectory ids to roll out; null = every training trajectory (0..n_train−1)."""
    bodies: list[Body] = [Body()]
    cycle_times: list[PosFloat] = [3.0]
    """Squat cycle times, s."""
    control_steps: list[Annotated[float, Field(gt=0, le=0.05)]] = [0.002]
    """Control steps, s (the paper: several, larger ones giving larger tracking errors)."""
    cycles_per_run: Annotated[int, Field(ge=1)] = 1
    """Squat cycles in one rollout."""
    disturbance: bool = False
    """Apply the config's disturbance during data generation."""
    seed: int = 0
    """Base of the per-run seeds (run seed = seed + run id)."""
    initial_offset_deg: NonNegFloat = 0.0
    """Robot joints start offset from the human's by U(−a, a) degrees drawn from the run's
    seed (0: aligned, the rollouts are then fully deterministic)."""
    sampling: Sampling | None = None
    """Draw bodies, cycle times and disturbances over the population (then ``bodies``,
    ``cycle_times`` and ``disturbance`` are not used); null: the grid."""
    recorded: list[Recorded] = []
    """Recorded squats added to the rollouts: each at every ``control_steps``, without the
    disturbance (unless ``disturbance``), beside the grid or the sampled plan."""
    expert: Literal["nmpc", "coupled"] = "nmpc"
    """The teacher whose torques the rollouts record and DAgger's labels come from: the
    paper's NMPC, or the interaction-aware one (``coupled``, docs/controllers.md)."""


class Dnn(_Strict):
    """The NMPC-imitating network and its training (Section 3.3)."""

    hidden: Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1)] = [50, 50, 50]
    """Hidden layer widths."""
    activation: Literal["tanh"] = "tanh"
    """tanh = the paper's bipolar sigmoid 2/(1+e^(−x)) − 1 = tanh(x/2), up to weight scale."""
    inputs: Literal[tuple(INPUT_SETS)] = "paper"
    """'paper': θ_R, θ̇_R, T_int, T_intd (12); 'paper+prev' adds the previous T_R (15);
    'paper+body' the subject's mass and height (14); 'paper+step' the control step (13)."""
    optimizer: Literal["rprop", "adam"] = "rprop"
    """'rprop': full-batch Resilient Backpropagation (the paper); 'adam': mini-batch."""
    epochs: Annotated[int, Field(ge=1)] = 275
    seed: int = 0
    """Seeds the weight initialisation and the validation split."""
    rprop_lr: PosFloat = 0.01
    """Rprop initial step size."""
    rprop_etas: tuple[PosFloat, PosFloat] = (0.5, 1.2)
    """Rprop step decrease and increase factors (η−, η+)."""
    rprop_step_sizes: tuple[PosFloat, PosFloat] = (1e-6, 1.0)
    """Rprop minimum and maximum step size."""
    adam_lr: PosFloat = 1e-3
    batch_size: Annotated[int, Field(ge=1)] = 4096
    """Adam mini-batch size."""
    val_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.1
    """Share of the (non-held-out) runs kept for validation, whole runs only."""
    val_bodies: list[Body] = []
    """Bodies whose every run goes to validation (held-out bodies)."""
    checkpoint_every: Annotated[int, Field(ge=1)] = 25
    """Epochs between resumable checkpoints."""
    data: Literal["memory", "stream"] = "memory"
    """How the training rows reach the trainer: 'memory' reads every dataset into memory
    once (fastest; memory grows with the data: about 1.6 GB for the paper's 7.1 M samples);
    'stream' writes the scaled rows to the stage's work folder and reads them a chunk at a
    time each epoch (memory flat in the data's size; full-batch Rprop only).  Both give the
    same model bit for bit, so it is not in the model's key."""
    chunk_rows: Annotated[int, Field(ge=1024)] = 16384
    """Rows per forward/backward chunk of a full-batch epoch: bounds memory, and 16k rows
    keep the activations in cache (3× faster per epoch than 1M-row chunks, measured)."""
    threads: Annotated[int, Field(ge=1)] | None = None
    """Torch CPU threads (and the fused kernel's); null = every core."""
    kernel: Literal["torch", "fused"] = "torch"
    """The full-batch passes (Rprop's epochs, the validation and final MSE): 'torch', its
    autograd (the reference); 'fused', one C sweep of forward, error and backward over
    blocks of rows (exo/learn/fused_train.py, docs/training.md), CPU only.  The two agree to
    float32 rounding, not bit for bit, so they are different models in the cache."""
    exclude_diverged: bool = True
    """Leave out samples of diverged runs (the explicit filter of the data stage)."""
    exclude_failed_solves: bool = True
    """Leave out samples whose NMPC solve did not succeed."""


ControllerName = Literal[CONTROLLERS]


class Population(_Strict):
    """The population robustness evaluation (SPEC §9): bodies height × BMI (mass = BMI·h²),
    each under every cycle time (at ``base_disturbance_scale``) and every disturbance scale
    (at ``base_cycle_time``), on every held-out trajectory, for every controller."""

    heights: Annotated[list[Annotated[float, Field(gt=1.0, le=2.5)]], Field(min_length=1)] = [
        1.45, 1.56, 1.67, 1.78, 1.89, 2.00]
    """Body heights, m."""
    bmi: Annotated[list[Annotated[float, Field(gt=10, le=60)]], Field(min_length=1)] = [
        18.0, 23.7, 29.3, 35.0]
    """Body mass indices, kg/m²."""
    cycle_times: list[Annotated[float, Field(gt=0.2, le=20)]] = [1.25, 1.75, 3.0, 6.0]
    """Squat cycle times of the bodies × cycle-time map, s."""
    disturbance_scales: list[NonNegFloat] = [0.0, 1.0, 2.0, 3.0]
    """Factors on the disturbance amplitudes of the bodies × disturbance map."""
    base_cycle_time: Annotated[float, Field(gt=0.2, le=20)] = 1.75
    """Cycle time of the bodies × disturbance map, s."""
    base_disturbance_scale: NonNegFloat = 1.0
    """Disturbance scale of the bodies × cycle-time map."""
    trajectories: list[Annotated[int, Field(ge=0)]] | None = None
    """Trajectory ids; null = every held-out one (n_train..n_train+n_eval−1)."""
    n_cycles: Annotated[int, Field(ge=1, le=20)] = 1
    controllers: list[ControllerName] = list(EVALUATED)
    """The controllers evaluated on every cell (the learned ones need a trained model)."""
    calibrate: bool = False
    """In a world: each run's person calibrated first (``exo calibrate``'s manoeuvre and
    fit, ``calibration:``), the controllers' T_intd then from the calibrated person."""
    error_bounds: tuple[PosFloat, PosFloat, PosFloat] = (0.2, 0.1, 0.1)
    """A run is within bounds when RMS(T_int − T_intd) ≤ this × RMS(T_intd), per joint
    (ankle, knee, hip; SPEC §9)."""


class Evaluation(_Strict):
    """The unseen case of Section 4 (SPEC §8) and the population evaluation (SPEC §9)."""

    body: Body = Body(mass=80.0, height=1.90)
    cycle_time: PosFloat = 1.75
    """Squat cycle time, s."""
    n_cycles: Annotated[int, Field(ge=1, le=50)] = 2
    trajectory: Annotated[int, Field(ge=0)] = 25
    """A held-out trajectory id (≥ trajectories.n_train)."""
    control_step: Annotated[float, Field(gt=0, le=0.05)] = 0.002
    """Control step of the unseen case and of the whole population, s."""
    disturbance: bool = True
    ipopt_samples: Annotated[int, Field(ge=0)] = 100
    """States of the NMPC run re-solved by IPOPT for the paper-comparable NMPC timing."""
    population: Population = Population()
    recorded: list[Recorded] = []
    """Recorded squats evaluated for every controller beside the unseen case (report rows
    of their own), at ``control_step`` with ``disturbance``."""
    controllers: list[ControllerName] | None = None
    """The controllers run on the unseen case and the recorded squats, in this order; null:
    every one ``exo evaluate`` runs by default (the paper's and the PI baselines).  Must
    hold the paper's NMPC, NMPC-DNN and hybrid, which the report's figures compare."""


class Certify(_Strict):
    """``exo certify``: the distribution of cases a certificate is about, and what it
    claims.  Every run draws its body, squat, disturbance and initial offset
    independently from the ranges below (uniform unless said otherwise), seeded by
    (``seed``, the run's index), so the i-th run is the same case whatever N, the worker
    count or the executor; in a world (``world:``) each run meets its own draw of it."""

    seed: int = 0
    epsilon: Annotated[float, Field(gt=0, lt=1)] = 0.01
    """ε: the certificate claims P(a run stays within bounds) ≥ 1 − ε."""
    confidence: Annotated[float, Field(gt=0, lt=1)] = 0.999
    """1 − δ: the confidence of that claim."""
    controllers: Annotated[list[ControllerName], Field(min_length=1)] = ["nmpc", "nmpc+pi",
                                                                          "hybrid"]
    """Certified on the same draws."""
    heights: Range = (1.45, 2.00)
    """Body heights, m."""
    bmi: Range = (18.0, 35.0)
    """Body mass indices, kg/m² (mass = BMI · height²)."""
    bodies: list[Body] | None = None
    """Instead of the two ranges: a table of bodies, one drawn uniformly per run."""
    cycle_times: Range = (1.25, 6.0)
    """Squat cycle times, s."""
    cycle_time_scale: Literal["linear", "log"] = "linear"
    """'log': density ∝ 1/T over the range."""
    disturbance_scales: Range = (1.0, 1.0)
    """Factor on every disturbance amplitude (1: the paper's disturbance)."""
    disturbance_phase: Range = (0.0, 6.283185307179586)
    """Added to every disturbance term's phase, rad."""
    trajectories: list[Annotated[int, Field(ge=0)]] | None = None
    """Trajectory ids drawn from; null = every held-out one (n_train..n_train+n_eval−1)."""
    initial_offset_deg: NonNegFloat = 0.0
    """The exoskeleton starts this far (uniform in ±, degrees, per joint) from the human."""
    n_cycles: Annotated[int, Field(ge=1, le=20)] = 1
    control_step: Annotated[float, Field(gt=0, le=0.05)] | None = None
    """Control step, s; null = ``evaluation.control_step``."""
    error_bounds: tuple[PosFloat, PosFloat, PosFloat] | None = None
    """A run passes when it is stable and RMS(T_int − T_intd) ≤ this × RMS(T_intd) at
    every joint; null = ``evaluation.population.error_bounds`` (the same as exo evaluate)."""
    max_runs: Annotated[int, Field(ge=1)] = 5000
    """``--until-certified``: the most runs drawn (it fixes the schedule of looks)."""


class Dagger(_Strict):
    """Dataset aggregation: roll the learned controller out, label every state it
    visits with the expert's NMPC solution there, add them to the data, retrain."""

    rounds: Annotated[int, Field(ge=0, le=20)] = 0
    """Rounds; 0: none (the paper)."""
    controller: Literal[LEARNED] = "hybrid"
    """The learned controller that drives the rollouts (the expert only labels)."""
    sampling: Sampling = Sampling(seed=1000)
    """The conditions of each round's rollouts (``sampling.seed + round`` seeds round r);
    trajectories and control steps from ``dataset``."""
    epochs: Annotated[int, Field(ge=1)] = 100
    """Training epochs per round, warm-started from the previous round's model (its
    input and output scalers kept)."""
    rprop_lr: PosFloat = 0.001
    """Rprop's initial step size in a round (the warm start is near a minimum: the first
    training's 0.01 steps throw it out, measured on the smoke config: MSE 0.26 → 1.9 %)."""
    evaluate_rounds: bool = True
    """Evaluate every round's learned controllers on the population (the per-round
    robustness envelope of the report)."""


class Guard(_Strict):
    """A runtime guard for the learned controllers: when the network's input is
    outside the training envelope, the controller falls back.  Off reproduces the paper."""

    enabled: bool = False
    kind: Literal["range", "mahalanobis"] = "range"
    """'range': some input beyond the training min/max by more than ``margin``;
    'mahalanobis': the squared Mahalanobis distance of the scaled input from the training
    mean above ``threshold``."""
    margin: NonNegFloat = 0.1
    """Allowed excess beyond the training range, as a fraction of that range ('range')."""
    threshold: PosFloat | None = None
    """'mahalanobis': d² above which the guard fires; null: 2 × the largest d² of the
    training set (saved with the model)."""
    fallback: Literal["nmpc", "hold"] = "nmpc"
    """What runs while it fires: the NMPC expert, or the previous output held."""


class Checks(_Strict):
    """Checks made before a stage runs (they warn, they do not stop the run)."""

    max_loop_growth_rate: NonNegFloat = 2.0
    """Warn when the NMPC closed loop linearised at standing has a mode growing faster
    than this, 1/s (2: e-fold in 0.5 s, visible within one squat), exo.evaluate.stability."""
    max_reversing_moves_pct: NonNegFloat | None = 1.0
    """Warn when the NMPC's probe squats (exo.evaluate.stability.chatter_probe) reverse more than
    this share of their moves with |Δu| > 1 N·m at some joint, %; null: no probe."""


class Report(_Strict):
    """``exo report`` (no other stage reads it, so it moves no other artifact's key)."""

    goals_expected: bool = True
    """Whether this config is meant to meet the paper's goals: a miss is then shown as one
    ("NO", in red); false for a shrunken config (configs/smoke.yaml) that is not, whose
    misses are shown as expected ("no", in yellow)."""


# -- the world: how the plant may differ from what the controllers know (exo.model.world) ------

def _draw_parser(*, above: float | None = None, at_least: float | None = None):
    """A value a world draws per run, per joint: a number (every joint), three entries (one
    per joint, each a number or a distribution), or one distribution for every joint:
    ``{uniform: [lo, hi]}`` or ``{normal: [mean, sd]}`` (each joint drawn on its own; a
    normal draw is cut at mean ± 3 sd).  Canonical form: three entries ``("fixed", v)``,
    ``("uniform", lo, hi)`` or ``("normal", mean, sd)``; every value a draw can take must
    satisfy the bound (``above``: > it, ``at_least``: ≥ it)."""
    bound = (f"> {above:g}" if above is not None else f"≥ {at_least:g}" if at_least is not None
             else "")

    def ok(x: float) -> bool:
        return (above is None or x > above) and (at_least is None or x >= at_least)

    def num(x: Any) -> float:
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise ValueError(f"expected a number (got {x!r})")
        if x != x or x in (float("inf"), float("-inf")):
            raise ValueError(f"must be a finite number (got {x!r})")
        return float(x)

    def one(v: Any) -> tuple:
        if isinstance(v, list | tuple) and v and v[0] in ("fixed", "uniform", "normal"):
            # the canonical form (a dumped config read back): checked like the written one
            if len(v) != (2 if v[0] == "fixed" else 3):
                raise ValueError(f"expected a number or a distribution (got {list(v)!r})")
            v = v[1] if v[0] == "fixed" else {v[0]: list(v[1:])}
        if isinstance(v, dict):
            if len(v) != 1 or next(iter(v)) not in ("uniform", "normal"):
                raise ValueError(f"a distribution is {{uniform: [lo, hi]}} or "
                                 f"{{normal: [mean, sd]}} (got {v!r})")
            kind, pair = next(iter(v.items()))
            if not isinstance(pair, list | tuple) or len(pair) != 2:
                raise ValueError(f"{kind}: expected two numbers (got {pair!r})")
            a, b = num(pair[0]), num(pair[1])
            if kind == "uniform" and a > b:
                raise ValueError(f"uniform: lower bound {a:g} above upper bound {b:g}")
            if kind == "normal" and b < 0:
                raise ValueError(f"normal: sd must be ≥ 0 (got {b:g})")
            lo, hi = (a, b) if kind == "uniform" else (a - 3 * b, a + 3 * b)
            if bound and not (ok(lo) and ok(hi)):
                reach = f", which reaches {lo:g}…{hi:g}" if kind == "normal" else ""
                raise ValueError(f"must be {bound} for every draw (got {kind} {[a, b]}{reach})")
            return (kind, a, b)
        x = num(v)
        if not ok(x):
            raise ValueError(f"must be {bound} (got {x:g})")
        return ("fixed", x)

    def parse(v: Any):
        if isinstance(v, list | tuple) and not (v and v[0] in ("fixed", "uniform", "normal")):
            if len(v) != 3:
                raise ValueError(f"expected one value or three, one per joint (got {v!r})")
            return tuple(one(x) for x in v)
        e = one(v)
        return (e, e, e)

    return BeforeValidator(parse)


Draw = tuple
Factor = Annotated[Draw, _draw_parser(above=0.0)]
"""A multiplicative factor on a nominal value: > 0 for every draw."""
NonNegDraw = Annotated[Draw, _draw_parser(at_least=0.0)]
AnyDraw = Annotated[Draw, _draw_parser()]
ONE = (("fixed", 1.0),) * 3
ZERO = (("fixed", 0.0),) * 3


class WorldRobot(_Strict):
    """The exoskeleton as built, against the model every controller uses (robot:)."""

    mass_factor: Factor = ONE
    """Link masses (shank, thigh, upper body) × this."""
    com_factor: Factor = ONE
    """COM distances from the lower joint × this."""
    inertia_factor: Factor = ONE
    """Moments of inertia about the COM × this."""
    viscous_friction: NonNegDraw = ZERO
    """Joint friction b θ̇_R, N·m·s/rad (the controllers model none)."""
    coulomb_friction: NonNegDraw = ZERO
    """Coulomb friction F_c tanh(θ̇_R / friction_velocity), N·m."""
    friction_velocity: Annotated[float, Field(ge=0.002)] = 0.02
    """Smoothing velocity of the Coulomb term, rad/s (below it friction grows linearly, as
    a damping of F_c / v_s that the integration step then has to resolve)."""


class WorldHuman(_Strict):
    """The person as they are, against Winter's table from their mass and height, which
    every controller's T_intd = −G_e(θ) uses."""

    mass_factor: Factor = ONE
    """Segment masses (shank, thigh, head-arms-trunk) × this."""
    com_factor: Factor = ONE
    """Segment COM distances from the lower joint × this."""
    keep_total_mass: bool = True
    """Rescale the drawn segment masses to the entered total (a scale weighs a person
    right; the table's split between segments is what is wrong)."""


class WorldStraps(_Strict):
    """The straps as worn, against the nominal values of straps:."""

    stiffness_factor: Factor = ONE
    damping_factor: Factor = ONE
    lever_arm_factor: Factor = ONE
    """The true lever arm × this: the cuff force sensor reads F = T / r_true, which the
    controllers turn into T with the nominal r, so they read T_int / factor."""


class Sensing(_Strict):
    """What the controllers read instead of the true state (the metrics use the true)."""

    encoder_bits: Annotated[int, Field(ge=8, le=32)] | None = None
    """θ_R quantised to 2π / 2^bits (null: exact angles)."""
    velocity: Literal["exact", "difference"] = "exact"
    """θ̇_R as the embedded controller gets it: exact, or the backward difference of the
    (quantised) angle over one control step, then the first-order filter below."""
    velocity_cutoff_hz: PosFloat | None = None
    """Cutoff of the velocity's first-order filter, Hz (null: the raw difference)."""
    torque_noise: NonNegDraw = ZERO
    """σ of white noise on each T_int sample, N·m."""
    torque_bias: AnyDraw = ZERO
    """Constant offset of the T_int sensor, N·m."""
    torque_bandwidth_hz: PosFloat | None = None
    """First-order bandwidth of the T_int sensor, Hz (null: instantaneous)."""


class Actuation(_Strict):
    """Between the controller's command and the torque on the joint."""

    torque_limit: PosVec3 | None = None
    """|T_applied| ≤ this per joint, N·m (null: none)."""
    lag: NonNegDraw = ZERO
    """Time constant τ of the torque loop, s: dT/dt = (T_cmd − T) / τ (0: none)."""
    delay_steps: Annotated[int, Field(ge=0, le=10)] = 0
    """The torque computed at step k is applied from step k + this (≤ the NMPC's
    prediction horizon)."""


class WorldStudy(_Strict):
    """What ``exo evaluate`` adds in a world: the population once more in the ideal world
    (the same model; the report sets the two side by side) and each of the world's effects
    alone at its size here, on a few cells (the sensitivity chart)."""

    ideal_population: bool = True
    heights: Annotated[list[Annotated[float, Field(gt=1.0, le=2.5)]], Field(min_length=1)] = [
        1.45, 1.67, 2.00]
    """The sensitivity cells' heights, m (every one with every BMI)."""
    bmi: Annotated[list[Annotated[float, Field(gt=10, le=60)]], Field(min_length=1)] = [
        18.0, 35.0]
    cycle_time: Annotated[float, Field(gt=0.2, le=20)] = 1.75
    disturbance_scale: NonNegFloat = 1.0
    sensitivity: bool = True
    """false: no sensitivity study (only the world and, with ``ideal_population``, the
    ideal population)."""
    margins: bool = False
    """The robustness margins (exo.evaluate.margins): on the population's heights × BMIs, one 1.75 s
    squat each, with the loop delay (0–3 steps), the actuator lag (3–25 ms) or the straps'
    stiffness (1–0.3 × nominal) changed one at a time, the cells within bounds per
    controller, and the hardest setting at which each still holds 95 % of them."""
    margin_controllers: list[ControllerName] | None = None
    """The controllers of the margins; null: the population's."""


class World(_Strict):
    """A plant that differs from the controllers' model (exo.model.world).  Every draw is per
    run, seeded by ``seed`` and the run's identity, so a run is reproducible and two runs
    differ; what the controllers know is the nominal config (robot:, human: Winter,
    straps:) and, with ``nmpc.actuator_model``, the actuation's nominal lag and delay."""

    seed: Annotated[int, Field(ge=0)] = 0
    robot: WorldRobot = WorldRobot()
    human: WorldHuman = WorldHuman()
    straps: WorldStraps = WorldStraps()
    sensing: Sensing = Sensing()
    actuation: Actuation = Actuation()
    study: WorldStudy = WorldStudy()
    """Read by ``exo evaluate`` only (no rollout's key holds it)."""


class Calibration(_Strict):
    """``exo calibrate``: the relaxed person held by the robot in static poses, and the
    least-squares fit of their gravity's base parameters (docs/calibration.md)."""

    poses: Annotated[int, Field(ge=3, le=60)] = 12
    """Static poses, picked for conditioning from the squat's own postures."""
    settle: Annotated[float, Field(ge=0, le=10)] = 0.5
    """s held in each pose before the sensors are read (the person relaxing, the filters
    settling)."""
    hold: Annotated[float, Field(gt=0, le=30)] = 1.0
    """s over which each pose's readings are averaged."""
    move: Annotated[float, Field(ge=0, le=10)] = 0.8
    """s the robot takes from one pose to the next (counted in the manoeuvre's time)."""
    max_deflection: Annotated[float, Field(gt=0, le=0.5)] = 0.2
    """rad: the poses are those where the table's relaxed person settles within this of the
    robot (the straps carry them; deep squats, where gravity's pull nears the straps'
    stiffness, would let a relaxed person sag out of the cuffs)."""
    tone: NonNegFloat = 0.5
    """N·m σ of the residual muscle torque at each joint, a constant per pose (assumed:
    relaxed is never quite passive)."""
    passive_stiffness: NonNegVec3 = (5.0, 2.0, 5.0)
    """N·m/rad of the person's passive joint stiffness about standing (ankle, knee, hip),
    assumed for mid-range (measure yours); the fit estimates it with ``fit_passive``."""
    passive_spread: Annotated[float, Field(ge=0, lt=1)] = 0.5
    """Each person's passive stiffness is ``passive_stiffness`` × U(1 − spread, 1 + spread);
    the fit's prior on it has that mean and spread."""
    fit_passive: bool = True
    """Estimate a linear passive stiffness per joint (with the prior above) beside the base
    parameters and the sensor's bias (else the passive torque is left unmodelled)."""
    outlier: Annotated[float, Field(gt=1)] = 4.0
    """A pose whose standardised residual exceeds this at any joint is dropped (with its
    reason in the person file) and the fit redone."""
    seed: int = 0
    """Seeds the residual muscle torques."""


class _Config(_Strict):
    """The whole configuration."""

    name: str = "unnamed"
    human: Human = Human()
    robot: Robot = Robot()
    straps: Straps = Straps()
    nmpc: Nmpc = Nmpc()
    hybrid: Hybrid = Hybrid()
    disturbance: Disturbance = Disturbance()
    simulation: Simulation = Simulation()
    trajectories: Trajectories = Trajectories()
    simulate: Case = Case()
    dataset: Dataset = Dataset()
    dnn: Dnn = Dnn()
    evaluation: Evaluation = Evaluation()
    dagger: Dagger = Dagger()
    certify: Certify = Certify()
    guard: Guard = Guard()
    checks: Checks = Checks()
    report: Report = Report()
    motion: Motion = Motion()
    calibration: Calibration = Calibration()
    world: World | None = None
    """The plant as it is (sensing, actuation, model error); null: the ideal world, in
    which the plant is exactly the controllers' model (every paper figure)."""


def _with_controller_sections(base: type[_Config]) -> type[_Config]:
    """``base`` with a top-level section for every registered controller that owns one
    (:mod:`exo.config.registry`), at that section's defaults when a file leaves it out."""
    owned = registry.sections()
    clash = sorted(set(owned) & set(base.model_fields))
    if clash:
        raise ValueError(f"a controller's config section clashes with a built-in one: {clash}")
    return create_model("ExoConfig", __base__=base, __module__=__name__, __doc__=base.__doc__,
                        **{name: (model, model()) for name, model in owned.items()})


ExoConfig = _with_controller_sections(_Config)
"""The whole configuration: the built-in sections and every registered controller's."""
