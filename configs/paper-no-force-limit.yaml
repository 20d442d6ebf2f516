# Sensitivity variant of configs/paper.yaml: no motor force limit (a linear model, as in
# the paper).  It changes that one choice back and inherits the rest, the drive included
# (README "Sensitivity").
extends: paper.yaml
name: paper-no-force-limit
controller:
  force_limit: null                   # VARIANT: no motor limit
