# Sensitivity variant of configs/paper.yaml: a 1 m stroke (the paper's unit step) with
# the 2 kN motor.  It changes that one choice back and inherits the rest, the drive
# included (README "Sensitivity").
extends: paper.yaml
name: paper-unit-stroke
trajectories:
  step:
    reference: {amplitude: 1.0}       # VARIANT: unit step (m)
  pulses:
    reference: {amplitude: 1.0}       # VARIANT: 1 m pulses
