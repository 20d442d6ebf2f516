# A pick-and-place cycle of the machine of configs/paper.yaml (issue 19): 0.1 m X moves
# on a jerk-limited profile with mass feedforward, Z going down after each X move and
# up as the next starts, for the four catalogue radii, LTI and optimised LPV PID.
# It extends paper.yaml and holds only what the placement cycle changes: the plant, the
# model, the drive (8 kHz PID, one sample of delay, 1 kHz current loop) and the verdict
# are paper.yaml's, and so is the optimiser (move_and_settle, M_S <= 2 asked of the
# drive's loop: ms_penalty) but for its gain box below.  paper.yaml's
# `step` and `pulses` trajectories are inherited but no table runs them.
# configs/pick-place-no-feedforward.yaml is the same study without the feedforward
# (a study has one controller section: two files compare "feedforward on and off").
extends: paper.yaml
name: pick-place
description: >-
  Pick-and-place cycle: six 0.1 m jerk-limited X moves with mass feedforward while Z
  goes down and up between them; LTI and LPV PID for the four catalogue beam radii.

trajectories:
  # Table I (the fixed-length LTI tunings the LPV schedules start from): one move
  move:
    reference: {kind: point_to_point, targets: [0.1], v_max: 2.0, a_max: 30.0,
                j_max: 1000.0, dwell: 0.25, delay: 0.0}
    duration: 0.4                     # s: the 0.149 s move and 0.25 s at rest
  # Tables II-IV: 0 -> 0.1 -> 0 m three times (six moves of 0.149 s, 0.150 s dwells).
  #   v_max 2 m/s: linear-motor placement axes run at 1-3 m/s (a 0.1 m move reaches
  #                1.34 m/s at these a_max, j_max: the run's notes say so).
  #   a_max 30 m/s^2 (about 3 g): the feedforward takes m a = 842 N (r = 12 mm, 28.1 kg)
  #                to 942 N (r = 20 mm, 31.4 kg) of the 2 kN motor, leaving more than
  #                1 kN to the PID (F_max/m = 64-73 m/s^2 would leave it nothing).
  #   j_max 1000 m/s^3: a jerk phase a_max/j_max = 30 ms, one period of the first beam
  #                mode at its lowest (34 Hz, l = 0.53 m): such a phase excites it little.
  #   dwell 0.15 s: the pick or place (~50 ms of Z at the target) plus the settling of
  #                the move into a placement band of tens of um.
  pick_cycle:
    reference: {kind: point_to_point, stroke: 0.1, count: 3, v_max: 2.0, a_max: 30.0,
                j_max: 1000.0, dwell: 0.15, delay: 0.0}
    # Z down (l 0.53 -> 0.33 m in 0.1 s) from 50 ms before each X move ends, up again
    # (0.33 -> 0.53 m in 0.1 s) from 50 ms before the next starts: Z moves during the
    # end and the start of the X moves, as a placement machine overlaps them.  Move k
    # (k = 0..5) starts at 0.2993 k s and ends 0.1493 s later.
    length:
      kind: table
      times: [0.0, 0.0993, 0.1993, 0.2493, 0.3493, 0.3986, 0.4986, 0.5486, 0.6486, 0.6979,
              0.7979, 0.8479, 0.9479, 0.9972, 1.0972, 1.1472, 1.2472, 1.2965, 1.3965,
              1.4465, 1.5465, 1.5958, 1.6958, 1.8]
      values: [0.53, 0.53, 0.33, 0.33, 0.53, 0.53, 0.33, 0.33, 0.53, 0.53, 0.33, 0.33,
               0.53, 0.53, 0.33, 0.33, 0.53, 0.53, 0.33, 0.33, 0.53, 0.53, 0.33, 0.33]
    duration: 1.8                     # s: the six moves and their dwells

controller:
  setpoint_weights:
    # c = 1: derivative on the error.  paper.yaml's c = 0 avoids the kick of a step's
    # edge; a jerk-limited profile has no edge, and with c = 0 the derivative would act
    # on -y alone and brake every move with K_D v_r (14.6 kN at 1 m/s with the 12 mm
    # gains), a force no mass feedforward removes.
    derivative: 1.0
  # F_m = sat(m a_r + F_PID): the PID corrects only what the rigid-mass model of the
  # axis does not predict (the beam's modes, the frame, the carriage)
  feedforward:
    mass: moving_mass                 # kg: motor + beam + gripper at each design's radius
    viscous: 0.0                      # N s/m: the plant model has no viscous friction

studies:
  table1: {trajectory: move}
  table2: {trajectory: pick_cycle}    # LTI PID per radius
  table3: {trajectory: pick_cycle}    # nominal radius: LTI vs LPV PIDs
  table4: {trajectory: pick_cycle}    # optimised LPV PID per radius

optimiser:
  # Hz, f_bw = sqrt(K_P/m)/2pi.  Floor 14 Hz: the position loop must hold the head in
  # its settle band against what the model leaves out (guide and cable-chain friction,
  # the cogging of an iron-core motor: ~10 N on this 28 kg axis); 10 N within 50 um is
  # K_P >= 2e5 N/m, f_bw >= 12.7 Hz (r = 20 mm, 31.4 kg) to 13.6 Hz (10 mm, 27.5 kg).
  # In paper.yaml's 0.5-200 Hz box the 16 mm LTI PID came out at K_P = 4.2e3 N/m
  # (1.9 Hz): the feedforward made the moves, and 10 N would push the head 2.4 mm off
  # (for seconds: K_I/K_P = 0.72 1/s).
  bandwidth_range_hz: [14.0, 200.0]
  start_bandwidths_hz: [15.0, 25.0, 40.0]  # LTI starts: at the floor / below / inside the 32-66 Hz first mode
