# A design-space exploration of the X axis (docs/development.md "Design space, clusters and shards"):
# 9 beam radii × {LTI PID, interpolated LPV PID, optimised LPV PID} × 3 trajectories,
# each design re-evaluated on 4 plant variations (±10 % bending stiffness E, ±10 %
# beam mass density ρ) for a robustness view.  108 tuning jobs + 324 evaluations on
# 45 plant models.  Run:  cddopt run configs/design-space.yaml [--backend dask]
#                         [--shard i/N]   then   cddopt report results/design-space
name: design-space
description: >-
  Radius 8-24 mm in 2 mm steps, LTI and LPV PID, three pick-and-place trajectories,
  robustness to ±10 % stiffness and mass; Pareto fronts of TV1 vs TV2 and of beam
  mass vs TV2.

radii: [0.008, 0.010, 0.012, 0.014, 0.016, 0.018, 0.020, 0.022, 0.024]   # m
nominal_radius: 0.012                                                     # m

model:
  # 40 elements: the first flexible mode equals the 100-element value to 0.01 %
  # (cddopt modes --n-elements 40 vs 100, r = 8 mm, l = 0.33 and 0.53 m).
  fem: {n_elements: 40, theory: euler-bernoulli}
  reduction: {n_modes: 2}
  grid: {n_lengths: 12, min_length: 0.33, max_length: 0.53}
  # Not the paper's affine law in l (up to 15 % frequency error over this range):
  # a cubic in l^-1.5 (< 0.01 %, docs/development.md "Modelling choices"), so that the ranking of
  # designs is not an artefact of the plant fit.
  fit: {basis: "power:-1.5", degree: 3}

trajectories:
  step:                          # the fixed-length LTI tunings the LPV schedules start from
    reference: {kind: step, amplitude: 0.1, delay: 0.0}   # m: one 0.1 m stroke (as paper.yaml)
    duration: 0.5
  pulses:                        # the paper's Fig. 11: 5 moves while l sweeps 0.53 -> 0.33 -> 0.53 m
    reference: {kind: pulses, amplitude: 0.1, period: 0.4, duty: 0.5, count: 5, delay: 0.0}
    length: {kind: sweep}
    duration: 2.0
  fast_pulses:                   # twice the move rate
    reference: {kind: pulses, amplitude: 0.1, period: 0.2, duty: 0.5, count: 10, delay: 0.0}
    length: {kind: sweep}
    duration: 2.0
  pick_cycle:                    # Z goes down (l 0.53 -> 0.33 m in 0.1 s) after each X move, up before the next
    reference: {kind: pulses, amplitude: 0.1, period: 0.4, duty: 0.5, count: 5, delay: 0.0}
    length:
      kind: table
      times: [0.0, 0.05, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.95, 1.05, 1.15,
              1.25, 1.35, 1.45, 1.55, 1.65, 1.75, 1.85, 1.95, 2.0]
      values: [0.53, 0.53, 0.33, 0.33, 0.53, 0.53, 0.33, 0.33, 0.53, 0.53, 0.33, 0.33, 0.53,
               0.53, 0.33, 0.33, 0.53, 0.53, 0.33, 0.33, 0.53, 0.53]
    duration: 2.0

studies:                         # the paper's tables are not part of this study ...
  table1: {enabled: false, lengths: [0.33, 0.43, 0.53], trajectory: step}   # ... but its lengths start the LPV designs
  table2: {enabled: false}
  table3: {enabled: false}
  table4: {enabled: false}

design_space:
  trajectories: [pulses, fast_pulses, pick_cycle]
  controllers: [lti, lpv]
  variations:
    - {name: E-10, scale: {youngs_modulus: 0.9}}
    - {name: E+10, scale: {youngs_modulus: 1.1}}
    - {name: rho-10, scale: {density: 0.9}}
    - {name: rho+10, scale: {density: 1.1}}

# The machine of paper.yaml (docs/model.md §5; the reasons of each value there): 0.1 m
# strokes, a 2 kN motor, derivative on the measurement, anti-windup, and the drive (PID
# sampled at 8 kHz, one sample of delay, a 1 kHz current loop), so that every design is
# one a drive could run.  fast_pulses' 0.1 s moves are still feasible at 2 kN (a 0.1 m
# bang-bang move takes 0.075 s on the 28 kg axis).
controller:
  derivative_freq_hz: 1000.0
  sample_period: 1.25e-4              # s: 8 kHz, the position-loop rate of a servo drive of this class
  force_limit: 2000.0                 # N, peak force of a linear motor for this axis
  setpoint_weights: {proportional: 1.0, derivative: 0.0}   # derivative on the measurement
  anti_windup: true
  drive:
    delay_samples: 1                  # read the encoder, compute, write: one sample
    current_loop_bandwidth_hz: 1000.0 # Hz: the force loop of a linear-motor drive (1-3 kHz), first order
    current_loop_order: 1

solver: {method: fast, step: null}
optimiser:                            # LM tuning inside the physical gain box (docs/development.md "Tuning")
  max_evaluations: 1000               # simulations per tuning (as paper.yaml: saturated costs are flat)
  ftol: 1.0e-8                        # relative cost change at which LM stops
  xtol: 1.0e-8
  fd_step: 1.0e-6
  start_bandwidths_hz: [5.0, 15.0, 40.0]   # LTI starts: below / half of / inside the 32-66 Hz first mode
  full_runs: 1                        # LM from the best-screened start
  bandwidth_range_hz: [0.5, 200.0]    # f_bw = sqrt(K_P/m)/2pi
  damping_range: [0.1, 5.0]           # zeta = K_D / (2 sqrt(m K_P))
  integral_ratio_range: [1.0e-3, 1.0] # (K_I/K_P) / (2 pi f_bw)

output:
  directory: results/{name}
  cache: .cddopt-cache
jobs: 2
