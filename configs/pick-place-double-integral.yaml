# Variant of configs/pick-place.yaml: the paper's gripper output, x_g the double integral of the
# LPV model a_g/F_m (docs/model.md §2.4, paper eqs. 12-14), instead of x_g = x_m + d.
# Everything else as in pick-place.yaml.  Kept to measure what the formulation changes: with l
# moving under load it leaves the gripper drifting away from the motor at rest.
extends: pick-place.yaml
name: pick-place-double-integral
model:
  gripper_output: paper_double_integral
