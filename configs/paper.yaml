# The paper's experiment (Aliyari & Vossoughi, arXiv 2510.00188) with the defaults of
# docs/SPEC.md for what the paper leaves out.  Units: SI, angles in degrees where the
# key says _deg.  Every field is documented in exo/config/schema.py.
name: paper

human:
  brain:                    # feedback-linearising "brain" (SPEC §4): ë + Kd ė + Kp e = 0
    kp: [400.0, 400.0, 400.0]   # 1/s²  (20 rad/s, critically damped with kd)
    kd: [40.0, 40.0, 40.0]      # 1/s
  sensing_delay: 0.002      # s, lag of the felt T_int the brain compensates (SPEC §4)

robot:                      # SPEC §3: slender rods, joints aligned with the human's
  masses: [2.5, 3.5, 5.0]   # kg
  com_fraction: [0.5, 0.5, 0.5]
  lengths: null             # null = the human's link lengths

straps:                     # SPEC §4; docs/model.md, "Strap model", has the choice
  stiffness: [1000.0, 1000.0, 1000.0]  # N·m/rad     (4.0 / 6.25 / 6.25 kN/m cuffs: K = k r²)
  damping: [200.0, 100.0, 100.0]      # N·m·s/rad   (800 / 625 / 625 N·s/m: B = c r²)
  lever_arm: [0.5, 0.4, 0.4]          # m, F = T / r (effective torque arm)

nmpc:                       # SPEC §5, Eqs. 2–3, 8–9
  prediction_horizon: 3
  control_horizon: 3
  r1_diag: [1.0, 1.0, 1.0, 0.05, 0.05, 0.05]
  r2: 1.0e-5                # at reference_step; × h / reference_step at a step h
  reference_step: 0.002     # s (null: r2 at every step, the paper literally: 4 and 8 ms chatter)
  du_max: 5.0               # N·m per step
  c1: [0.04, 0.04, 0.08]    # 0.8 × the paper's C1, C2: theirs chatter at 2 ms on 60 kg bodies
  c2: [0.008, 0.008, 0.024] # (docs/SPEC.md, "One expert at every control step")
  cost_scale: 1.0e5
  max_iter: 20
  tol: 1.0e-10              # N·m
  disturbance_observer:     # offset-free NMPC (docs/SPEC.md); null: the paper's NMPC
    bandwidth_hz: 5.0       # d̂'s time constant 32 ms at every control step
    joints: [ankle, knee, hip]
    outputs: [ankle_velocity, knee_velocity, hip_velocity]
    limit: 50.0             # N·m
  solver: auto

hybrid:                     # Eq. 10
  kp: 0.2
  ki: 0.13
  anti_windup: true         # with the move bound on, the sum would wind up to 1e5 N·m on
  integral_limit: 20.0      # 6 s squats and tip tall bodies over (docs/results.md): |K_I Σ| ≤ 20 N·m
  output_limit: null
  rate_limit: 5.0           # N·m per step, = nmpc.du_max: the expert's own move bound, which
                            # the static network cannot learn (null: Eq. 10 exactly; docs/results.md)

disturbance:                # d(t) = 5 sin t + 0.2 sin(1000 t + π/2), N·m on every robot joint
  terms:
    - {amplitude: 5.0, frequency: 1.0, phase: 0.0}
    - {amplitude: 0.2, frequency: 1000.0, phase: 1.5707963267948966}

simulation:
  substeps: 4
  max_substep: 0.0005       # s, at most (resolves the 1000 rad/s disturbance term)
  stability_margin: 0.5     # substep ≤ this × the plant's largest stable RK4 step, per case
  joint_lower_deg: [10.0, -30.0, -180.0]
  joint_upper_deg: [130.0, 165.0, 45.0]

trajectories:               # SPEC §7
  seed: 2025
  n_train: 25
  n_eval: 5
  knee_flexion_deg: [60.0, 125.0]
  ankle_knee_ratio: [0.25, 0.45]
  com_offset: [0.0, 0.03]
  descent_fraction: [0.35, 0.5]
  hold_fraction: [0.0, 0.15]
  stand_fraction: 0.1
  foot_support: [-0.03, 0.10]
  plausibility:             # a drawn squat is kept only when it satisfies these
    max_hip_argument: 0.95  # |arcsine argument| of the hip solution (1: edge of reach)
    hip_min_deg: -160.0
    hip_max_deg: 10.0

motion:                     # recorded squats (docs/motion.md): how a .mot/.sto/.csv is read
  model: auto               # gait2392 if knee_angle is negative in flexion, else rajagopal
  coordinates: null         # a user mapping, with model: custom
  side: r                   # r | l | mean
  units: null               # deg | rad when the file does not say (inDegrees, [deg] names)
  cutoff_hz: 6.0            # zero-lag Butterworth low-pass (Winter's usual 6 Hz)
  filter_order: 2           # run forwards and backwards: the 4th-order zero-lag filter of Winter
  min_rate_hz: 50.0
  max_gap_s: 0.1            # missing values or dropped frames up to this long are interpolated
  min_depth_deg: 20.0       # a squat cycle: a knee-flexion peak this far above standing
  max_foot_tilt_deg: 10.0   # a note when the foot tilts more (exo's foot is flat)
  export_model: rajagopal   # coordinate names of every .mot exo writes

simulate:                   # `exo simulate` default case: a training condition
  body: {mass: 75.0, height: 1.70}
  cycle_time: 3.0
  n_cycles: 1
  trajectory: 0
  control_step: 0.002       # s
  disturbance: false
  controller: nmpc

dataset:                    # SPEC §7, Table 1
  bodies:
    - {mass: 60.0, height: 1.55}
    - {mass: 60.0, height: 1.65}
    - {mass: 60.0, height: 1.70}
    - {mass: 75.0, height: 1.60}
    - {mass: 75.0, height: 1.70}
    - {mass: 75.0, height: 1.75}
    - {mass: 90.0, height: 1.65}
    - {mass: 90.0, height: 1.75}
    - {mass: 90.0, height: 1.80}
  cycle_times: [1.5, 2.0, 2.5, 3.0, 4.0, 5.0]
  control_steps: [0.002, 0.004, 0.008]
  cycles_per_run: 2
  disturbance: false

dnn:                        # Section 3.3
  hidden: [50, 50, 50]
  activation: tanh          # = the paper's bipolar sigmoid up to weight scale
  inputs: paper             # θ_R, θ̇_R, T_int, T_intd; paper+prev adds the previous T_R
  optimizer: rprop          # full batch, as the paper; adam: mini-batch
  epochs: 275
  seed: 0
  rprop_lr: 0.01
  rprop_etas: [0.5, 1.2]
  rprop_step_sizes: [1.0e-6, 1.0]
  adam_lr: 0.001
  batch_size: 4096
  val_fraction: 0.1         # of the remaining runs, whole runs only
  val_bodies: [{mass: 75.0, height: 1.70}]   # every run of these bodies is held out
  checkpoint_every: 25
  chunk_rows: 16384
  threads: null             # every core
  exclude_diverged: true
  exclude_failed_solves: true

evaluation:                 # Section 4, SPEC §8: conditions the network never saw
  body: {mass: 80.0, height: 1.90}
  cycle_time: 1.75
  n_cycles: 2
  trajectory: 25             # held out (ids ≥ trajectories.n_train)
  control_step: 0.002       # s, also the population's
  disturbance: true
  ipopt_samples: 100        # NMPC states re-solved by IPOPT (the paper's kind of NLP solver)
  population:               # SPEC §9: every adult a user may fit the exoskeleton to
    heights: [1.45, 1.56, 1.67, 1.78, 1.89, 2.00]   # m
    bmi: [18.0, 23.7, 29.3, 35.0]                   # kg/m², mass = BMI · height²
    cycle_times: [1.25, 1.75, 3.0, 6.0]             # s, map 1 (at base_disturbance_scale)
    disturbance_scales: [0.0, 1.0, 2.0, 3.0]        # map 2 (at base_cycle_time)
    base_cycle_time: 1.75
    base_disturbance_scale: 1.0
    trajectories: null                              # every held-out trajectory
    n_cycles: 1
    controllers: [nmpc, nmpc+pi, pi, nmpc-dnn, hybrid]
    error_bounds: [0.2, 0.1, 0.1]                   # × RMS T_intd, ankle / knee / hip
  recorded:                 # recorded squats beside the unseen case (docs/motion.md)
    - file: ../tests/data/opencap_squats1.mot  # OpenCap: five squats, 8 s (tests/data/README.md);
                                             # a path relative to this file
      cycle: null                            # the whole recording
      body: {mass: 75.0, height: 1.75}       # assumed: the file has no subject data

certify:                    # exo certify (docs/certify.md): i.i.d. draws over SPEC §9's adults
  seed: 0
  epsilon: 0.01             # claim P(stable and within error_bounds) ≥ 1 − ε ...
  confidence: 0.999         # ... at confidence 1 − δ: N = ⌈ln δ / ln(1 − ε)⌉ = 688 runs
  controllers: [nmpc, nmpc+pi, hybrid]   # certified on the same draws
  heights: [1.45, 2.00]     # m, uniform
  bmi: [18.0, 35.0]         # kg/m², uniform; mass = BMI · height²
  cycle_times: [1.25, 6.0]  # s, uniform
  disturbance_scales: [1.0, 1.0]         # the paper's disturbance ...
  disturbance_phase: [0.0, 6.283185307179586]   # ... at a uniform phase, rad
  trajectories: null        # every held-out trajectory
  initial_offset_deg: 0.0
  n_cycles: 1
  control_step: null        # evaluation.control_step
  error_bounds: null        # evaluation.population.error_bounds
  max_runs: 5000            # --until-certified: the most runs, which fixes its looks

checks:                     # pre-run checks: they warn, they do not stop a run
  max_loop_growth_rate: 2.0 # 1/s; NMPC loop linearised at standing (exo.evaluate.stability)
