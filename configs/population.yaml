# Learned controllers for the whole adult population: the paper's model and
# controller (paper.yaml, which stays the paper's experiment), trained on bodies, cycle
# times and disturbances drawn over the population of SPEC §9, then DAgger rounds.
# `make population` runs gen-data → train → dagger → evaluate → report on it.
extends: paper.yaml
name: population

# one set of ranges for the training data and for DAgger's rollouts (YAML anchor)
dataset:
  sampling: &population
    runs: 3600
    seed: 0
    heights: [1.45, 2.00]          # m, SPEC §9
    bmi: [18.0, 35.0]              # kg/m²
    cycle_times: [1.25, 6.0]       # s
    disturbance_share: 0.5         # of the runs have the disturbance ...
    disturbance_scales: [0.0, 3.0] # ... at a random amplitude factor and a random phase
  control_steps: [0.002, 0.004, 0.008]
  cycles_per_run: 1
  initial_offset_deg: 2.0          # robot joints start U(−2°, 2°) off the human's

dnn:
  inputs: paper+step               # + the control step (the data mixes 2, 4 and 8 ms):
                                   # measured best here (docs/results.md: at round 0, 163 cells within
                                   # bounds against 160 with the body, 147 with the paper's)
  epochs: 250
  val_bodies: []                   # every body is drawn once: validation = 10 % of the runs

dagger:
  rounds: 3
  controller: hybrid               # the controller a user runs drives the rollouts
  sampling:
    <<: *population
    runs: 800
    seed: 1000
    cycle_time_scale: log          # fast squats, where the hybrid trails NMPC + PI most,
                                   # get as many samples as slow ones (docs/results.md)
  epochs: 75
  rprop_lr: 0.001
  evaluate_rounds: true
