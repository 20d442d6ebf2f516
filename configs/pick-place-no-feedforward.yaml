# configs/pick-place.yaml without the force feedforward: the PID alone follows the
# jerk-limited profile (a study has one controller section: two files compare
# "feedforward on and off").  Everything else as in pick-place.yaml (and so paper.yaml's
# plant, model, drive, verdict and optimiser).
extends: pick-place.yaml
name: pick-place-no-feedforward
description: >-
  Pick-and-place cycle: six 0.1 m jerk-limited X moves, the PID alone (no
  feedforward), while Z goes down and up between them; LTI and LPV PID for the four catalogue beam radii.
controller:
  feedforward: null                   # the PID alone
