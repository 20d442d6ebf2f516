# A pick-and-place cycle of the machine of configs/paper.yaml (issue 19): 0.1 m X moves
# on a jerk-limited profile with mass feedforward, Z going down after each X move and
# up as the next starts, for the four catalogue radii, LTI and optimised LPV PID.
# configs/pick-place-no-feedforward.yaml is the same study without the feedforward
# (a study has one controller section: two files compare "feedforward on and off").
# Everything else (plant, model, solver, optimiser) as in paper.yaml.
name: pick-place
description: >-
  Pick-and-place cycle: six 0.1 m jerk-limited X moves with mass feedforward while Z
  goes down and up between them; LTI and LPV PID for the four catalogue beam radii.

plant:
  beam:
    youngs_modulus: 2.12e11     # N/m^2
    density: 7800.0             # kg/m^3
    poisson_ratio: 0.3
    damping_ratio: 0.01         # modal, flexible modes
    total_length: 0.53          # m
    motor_mass: 25.0            # kg
    clamp_stiffness: 2.5e11     # N/m
    gripper_mass: 1.2           # kg
  frame:
    frame_mass: 169.0           # kg (frame + Y motors)
    frame_stiffness: 2.6e7      # N/m
    frame_damping: 2500.0       # N s/m
    carriage_mass: 13.9         # kg
    carriage_stiffness: 9.2e6   # N/m
    carriage_damping: 1000.0    # N s/m

radii: [0.010, 0.012, 0.016, 0.020]   # m, catalogue
nominal_radius: 0.012                 # m

model:
  fem: {n_elements: 100, theory: euler-bernoulli}
  reduction: {n_modes: 2}
  grid: {n_lengths: 20, min_length: 0.33, max_length: 0.53}
  # p(l) = p0 + p1 f(l) (eq. 11, degree 1); f is left open by the paper. auto keeps the
  # f = l^k (k = 1, -1, -1.5, -2, -2.5, -3) with the least off-grid frequency error: a
  # clamped beam's frequencies go as l^-2, a dominant tip mass makes the first l^-1.5,
  # the 1.2 kg gripper sits in between; k = 1 is the paper's affine law (12 % off-grid).
  fit: {basis: auto, degree: 1}
  # x_g = x_m + d, d the elastic part of (a_g - a_m)/F_m (docs/model.md §2.4): a beam
  # at rest has x_g = x_m (no deflection without force), whatever l did meanwhile.  The
  # paper's x_g = double integral of a_g keeps a velocity error once l has changed under
  # load (0.39 mm/s after one 0.1 m move with Z moving, r = 12 mm, any loop): the variant
  # configs/*-double-integral.yaml.
  gripper_output: relative_deflection

# The stroke (reference amplitude) is 0.1 m: a feeder-to-board move of a placement head.
# The paper's unit step is a normalisation of a linear model; once the motor force is
# limited the stroke matters (a 2 kN motor covers 0.1 m in 2*sqrt(0.1 m / 71 m/s^2) =
# 0.075 s at best, inside the 0.2 s plateaus of the pulse train).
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
  derivative_freq_hz: 1000.0          # derivative filter corner (docs/model.md §3 default)
  sample_period: null                 # continuous-time PID
  # N: peak force of an iron-core linear motor sized for this 28 kg axis (motors of this
  # class give 1.5-3 kN peak); 2 kN is 7 g on the moving mass.
  force_limit: 2000.0
  setpoint_weights:
    proportional: 1.0                 # b: proportional on the error (the standard (docs/model.md §3) PID)
    # c = 1: derivative on the error.  paper.yaml's c = 0 avoids the kick of a step's
    # edge; a jerk-limited profile has no edge, and with c = 0 the derivative would act
    # on -y alone and brake every move with K_D v_r (14.6 kN at 1 m/s with the 12 mm
    # gains), a force no mass feedforward removes.
    derivative: 1.0
  anti_windup: true                   # conditional integration while F_m is saturated
  # F_m = sat(m a_r + F_PID): the PID corrects only what the rigid-mass model of the
  # axis does not predict (the beam's modes, the frame, the carriage)
  feedforward:
    mass: moving_mass                 # kg: motor + beam + gripper at each design's radius
    viscous: 0.0                      # N s/m: the plant model has no viscous friction

studies:
  table1: {enabled: true, lengths: [0.33, 0.43, 0.53], trajectory: move}
  table2: {enabled: true, trajectory: pick_cycle}   # LTI PID per radius
  table3: {enabled: true, trajectory: pick_cycle}   # nominal radius: LTI vs LPV PIDs
  table4: {enabled: true, trajectory: pick_cycle}   # optimised LPV PID per radius

verdict:                              # when a design counts (cddopt.verdict)
  tv_limit: 2.0                       # the paper's limit on TV2
  reach_tolerance: 0.02               # every move within 2 % of the stroke by the next edge
  min_bandwidth_hz: 0.5               # below: no position loop
  # m: a move has settled when the gripper stays this close to its target; 50 um is the
  # placement accuracy of a chip shooter (+-50 um at 3 sigma for 0402 chips)
  settle_band: 50.0e-6

solver: {method: fast, step: null}
optimiser:                            # LM tuning inside the physical gain box (docs/development.md "Tuning")
  # simulations per tuning, all starts included: the most any tuning of this study needs
  # is 776 (r = 10 mm, optimised LPV PID: the saturated cost is flat); 1000 leaves margin
  max_evaluations: 1000
  # relative cost change at which LM stops: 1e-6, as the move_and_settle cost has curved
  # valleys along which LM creeps by ~1e-6 per iteration (r = 12 mm, l = 0.53 m: 1000
  # simulations without converging at 1e-8; at 1e-6 258, gains within 0.06 %)
  ftol: 1.0e-6
  xtol: 1.0e-8
  fd_step: 1.0e-6
  start_bandwidths_hz: [5.0, 15.0, 40.0]   # LTI starts: below / half of / inside the 32-66 Hz first mode
  # LM from every start: the study then says when starts end at different designs
  # (more than 1 % apart) and keeps the best by the objective
  full_runs: 3
  bandwidth_range_hz: [0.5, 200.0]    # f_bw = sqrt(K_P/m)/2pi
  damping_range: [0.1, 5.0]           # zeta = K_D / (2 sqrt(m K_P))
  integral_ratio_range: [1.0e-3, 1.0] # (K_I/K_P) / (2 pi f_bw)
  # move_and_settle (docs/model.md §2.7): eq. 17's tracking error plus the gripper inside
  # verdict.settle_band in the second half of every plateau and TV2 <= tv_limit (soft).
  # Eq. 17 alone is set by the travel time of a saturated move: its optimum at r = 16 and
  # 20 mm is a loop that never settles (configs/paper-tracking.yaml keeps it).
  objective: move_and_settle
  settle_window: 0.5                  # the second half of each plateau: the dwell

output:
  directory: results/{name}
  cache: .cddopt-cache
jobs: 2
