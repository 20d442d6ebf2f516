# Variant of configs/paper.yaml: the idealised loop (issue 20) — a continuous-time PID
# with no sampling, no computation delay, an ideal force source (no current loop) and no
# filters, the loop of every study before the drive.  Kept to measure what the drive
# changes (README "What the drive changed").  Everything else as in paper.yaml,
# the tuning's M_S bound (optimiser.ms_penalty) included, now on the idealised loop.
extends: paper.yaml
name: paper-continuous
controller:
  sample_period: null                 # continuous-time PID
  drive:                              # the idealised loop: no drive around the PID
    current_loop_bandwidth_hz: null   # an ideal force source (F_m = the command)
    lowpass: null                     # no filter on the PID output
    notches: []
