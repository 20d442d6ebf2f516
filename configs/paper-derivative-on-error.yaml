# Sensitivity variant of configs/paper.yaml: the derivative on the error (c = 1, the
# standard PID of docs/model.md §3) instead of on the measurement.  It changes that one
# choice back and inherits the rest, the drive included (README "Sensitivity").
extends: paper.yaml
name: paper-derivative-on-error
controller:
  setpoint_weights:
    derivative: 1.0                   # VARIANT: derivative on the error
