# The paper's experiment in the world as a hardware team meets it: the plant differs from
# what the controllers know (model error), they read sensors, not the state, and their
# torques reach the joints late and lagged.  Every value is drawn per run (seeded), so a
# population evaluation meets a spread of exoskeletons, people and fittings.  Sources and
# assumptions are on each line; docs/world.md says what each effect does alone.
# `make realistic` runs gen-data → train → evaluate → report on it.
extends: paper.yaml
name: realistic

nmpc:                       # the expert for this world (docs/world.md, "The expert"):
  r2: 4.0e-5                # 4 × paper: with one step of loop delay the paper's move
                            # weight rings the force loop (7 of 20 probe runs within bounds
                            # against 15: docs/world_expert.py)
  actuator_model: delay     # carry the state over the delay; the lag-aware prediction
                            # (lag+delay) tracks worse here: 3 of 20 against 15
hybrid:
  ki: 0.06                  # ½ paper: its integral rings with the lag and the delay
dataset:
  expert: coupled           # the learners imitate the interaction-aware NMPC: in this world
                            # it holds 162 of 168 cells against the paper expert's 36, and
                            # NMPC + PI on it 162 against 76 (docs/results.md)
evaluation:
  controllers: [nmpc, nmpc+pi, pi, nmpc-dnn, hybrid, coupled, coupled+pi, ff]
  population:
    controllers: [nmpc, nmpc+pi, pi, nmpc-dnn, hybrid, coupled, coupled+pi, ff]
coupled:                    # the interaction-aware NMPC for this world (docs/controllers.md);
                            # its robot and person come from one Kalman filter here, never
                            # from the encoder's difference (coupled.velocity: auto), with
                            # little white acceleration (coupled.robot_accel: 0.001, the
                            # default), so the model's error goes to the disturbance estimate;
                            # over 30 ms (coupled.horizon, the default: 162 cells of 168 alone
                            # and with the PI, against 157 and 161 over 40 ms)
  human_jerk: 100.0         # a slower person estimate than in the ideal world (2000)
  move_weight: 1.0          # 100 × the ideal world's: the ankle's moves ring otherwise

world:
  seed: 0
  robot:                    # the exoskeleton as built against its CAD model
    mass_factor: {uniform: [0.9, 1.1]}      # assumed ±10 %: cables, fasteners, covers
    com_factor: {uniform: [0.95, 1.05]}     # assumed ±5 % of the link length
    inertia_factor: {uniform: [0.8, 1.2]}   # assumed ±20 %: the rods are a simplification
    viscous_friction: {uniform: [0.1, 0.5]} # N·m·s/rad, assumed for geared joints
    coulomb_friction: {uniform: [0.5, 2.0]} # N·m at the joint, assumed (harmonic drives:
    friction_velocity: 0.02                 #   ~1 % of rated torque); measure yours
  human:                    # the person against Winter's table, which the controllers use:
    mass_factor:            # each segment between Winter's and de Leva's (1996, male) share
      - {uniform: [0.931, 1.0]}   # shank: de Leva 4.33 % of body mass, Winter 4.65 %
      - {uniform: [1.0, 1.416]}   # thigh: de Leva 14.16 %, Winter 10.0 %
      - {uniform: [0.889, 1.0]}   # head-arms-trunk: de Leva 60.3 %, Winter 67.8 %
    com_factor:             # COM from the lower joint, de Leva against Winter
      - {uniform: [0.977, 1.0]}   # shank: 55.4 % of its length from the ankle, Winter 56.7 %
      - {uniform: [1.0, 1.041]}   # thigh: 59.1 % from the knee, Winter 56.7 %
      - {uniform: [0.95, 1.05]}   # head-arms-trunk: assumed ±5 %
    keep_total_mass: true   # the scale is right; the split between segments is not
  straps:                   # the straps as worn: tightness changes with every donning
    stiffness_factor: {uniform: [0.7, 1.3]} # assumed ±30 %
    damping_factor: {uniform: [0.7, 1.3]}   # assumed ±30 %
    lever_arm_factor: {uniform: [0.95, 1.05]} # cuff placement, assumed ±5 % of the arm
  sensing:
    encoder_bits: 14        # a 14-bit absolute magnetic joint encoder (0.022° per count)
    velocity: difference    # backward difference of the encoder over one control step ...
    velocity_cutoff_hz: 50.0 # ... through a first-order 50 Hz filter, as embedded drives do
    torque_noise: 0.5       # N·m σ per sample at the cuff force sensors (in the torque's units)
    torque_bias: {uniform: [-0.5, 0.5]}  # N·m left after taring (drift over a session)
    torque_bandwidth_hz: 200.0  # strain-gauge amplifier's anti-alias filter
  actuation:
    torque_limit: null      # none: the population reaches 140 kg; a limit would set, not
                            # measure, which bodies fail
    lag: {uniform: [0.003, 0.008]}  # s: a torque loop of 20–50 Hz bandwidth (current-
                            # controlled motor through a gear and a compliant cuff)
    delay_steps: 1          # one fieldbus cycle between computing and applying a torque
                            # (EtherCAT / CANopen synchronous mode at the control rate)
  study:
    margins: true           # the hardest delay, lag and strap stiffness each controller
                            # still holds on 95 % of 24 bodies (exo.evaluate.margins, the report)
