# Sensitivity variant of configs/paper.yaml: the paper's objective, eq. 17 alone
# (optimiser.objective: tracking, with the tolerance and the single LM run it was
# shipped with) instead of move_and_settle.  It changes that one choice back and
# inherits the rest, the drive included (README "Sensitivity").
extends: paper.yaml
name: paper-tracking
optimiser:
  ftol: 1.0e-8                        # relative cost change at which LM stops
  full_runs: 1                        # LM from the best-screened start
  objective: tracking                 # eq. 17: 1/2 sum (r - x_g)^2 alone
