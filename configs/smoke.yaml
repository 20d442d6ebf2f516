# The pipeline on a reduced grid with the schema defaults, for CI: a check, not a design.
name: smoke
description: Two radii, coarse mesh and grid, short trajectories, few LM evaluations.
radii: [0.012, 0.020]
nominal_radius: 0.012
model:
  fem: {n_elements: 20}
  reduction: {n_modes: 2}
  grid: {n_lengths: 5, min_length: 0.33, max_length: 0.53}
  fit: {basis: l, degree: 1}
trajectories:
  step:
    reference: {kind: step}
    duration: 0.3
  pulses:
    reference: {kind: pulses, amplitude: 1.0, period: 0.4, duty: 0.5, count: 2}
    length: {kind: sweep}
    duration: 0.8
studies:
  table1: {lengths: [0.33, 0.53]}
optimiser:
  max_evaluations: 200                 # simulations per tuning, all starts included
output:
  directory: results/{name}
  cache: .cddopt-cache
jobs: 1
