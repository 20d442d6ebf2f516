# The co-design on the smoke study's reduced grid, for CI: a check, not a design.
name: codesign-smoke
description: One catalogue radius, coarse mesh and grid, short trajectories, 8 designs x 2 generations.
radii: [0.012]
nominal_radius: 0.012
model:
  fem: {n_elements: 20}
  reduction: {n_modes: 2}
  grid: {n_lengths: 5, min_length: 0.33, max_length: 0.53}
  fit: {basis: l, degree: 1}
trajectories:
  step:
    reference: {kind: step, amplitude: 0.1}
    duration: 0.3
  pulses:
    reference: {kind: pulses, amplitude: 0.1, period: 0.4, duty: 0.5, count: 2}
    length: {kind: sweep}
    duration: 0.8
controller:
  force_limit: 2000.0                  # N, the paper study's motor
  setpoint_weights: {derivative: 0.0}  # derivative on the measurement (configs/paper.yaml)
studies:
  table1: {lengths: [0.33, 0.53]}
optimiser:
  max_evaluations: 200                 # simulations per tuning, all starts included
codesign:
  controllers: [lti, lpv]
  trajectory: pulses
  radius: {kind: snapped, min: 0.010, max: 0.020, step: 0.002}   # m: 6 models
  objectives: [rms_error, rms_force, beam_mass]
  population: 8                        # the 2 sequential designs + 6 from the sample
  generations: 2
  seed: 1
output:
  directory: results/{name}
  cache: .cddopt-cache
jobs: 1
