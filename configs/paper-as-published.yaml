# Sensitivity variant of configs/paper.yaml: the paper as published — unit strokes, no
# force limit, the derivative on the error, f(l) = l, its objective (eq. 17 alone, one LM
# run from the best-screened start, ftol 1e-8, no robustness penalty), and its loop: a
# continuous-time PID on an ideal force source (the paper has no drive).  Everything
# else as in paper.yaml (README "Sensitivity").
extends: paper.yaml
name: paper-as-published
model:
  fit: {basis: l, degree: 1}          # VARIANT: the affine law in l
trajectories:
  step:
    reference: {amplitude: 1.0}       # VARIANT: unit step (m)
  pulses:
    reference: {amplitude: 1.0}       # VARIANT: 1 m pulses
controller:
  sample_period: null                 # VARIANT: continuous-time PID
  force_limit: null                   # VARIANT: no motor limit (a linear model)
  setpoint_weights:
    derivative: 1.0                   # VARIANT: derivative on the error
  drive:                              # VARIANT: no drive around the PID
    current_loop_bandwidth_hz: null   # an ideal force source (F_m = the command)
    lowpass: null                     # no filter on the PID output
    notches: []
optimiser:
  ftol: 1.0e-8                        # relative cost change at which LM stops
  full_runs: 1                        # LM from the best-screened start
  objective: tracking                 # eq. 17: 1/2 sum (r - x_g)^2 alone
  ms_penalty: false                   # VARIANT: the paper tunes without an M_S bound
