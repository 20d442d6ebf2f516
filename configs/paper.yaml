# The paper's studies (da Silva, Desmet, Van Brussel 2008, Tables I-IV) on the
# defaults of docs/model.md §1. Every value is SI; see docs/study-file.md for every key.
name: paper
description: >-
  X axis of the pick-and-place robot: LTI and LPV PID tuned by Levenberg-Marquardt
  on the gripper tracking error, for the four catalogue beam radii.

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
  step:                               # Table I: a step at a fixed length
    reference: {kind: step, amplitude: 0.1, delay: 0.0}   # m, one stroke
    duration: 0.5                     # s
  pulses:                             # Tables II-IV: pulses while l sweeps (Fig. 11)
    reference: {kind: pulses, amplitude: 0.1, period: 0.4, duty: 0.5, count: 5, delay: 0.0}
    length: {kind: sweep}             # 0.53 -> 0.33 -> 0.53 m over the run
    duration: 2.0                     # s

controller:
  derivative_freq_hz: 1000.0          # derivative filter corner (docs/model.md §3 default)
  # s: 8 kHz, the position-loop rate of a servo drive of this class (drives close it at
  # 4-16 kHz); the PID is sampled, its output held (ZOH) between samples
  sample_period: 1.25e-4
  # N: peak force of an iron-core linear motor sized for this 28 kg axis (motors of this
  # class give 1.5-3 kN peak); 2 kN is 7 g on the moving mass.
  force_limit: 2000.0
  setpoint_weights:
    proportional: 1.0                 # b: proportional on the error (the standard (docs/model.md §3) PID)
    # c = 0: derivative on the measurement, the usual industrial choice; on the error
    # the derivative kicks the motor with K_D*w_d*stroke at every edge of the reference.
    derivative: 0.0
  anti_windup: true                   # conditional integration while F_m is saturated
  drive:                              # around the PID (docs/model.md §3, §6 "The drive's loop")
    delay_samples: 1                  # read the encoder, compute, write: one sample
    # Hz: the force (current) loop of a linear-motor drive; 1-3 kHz at a 16 kHz PWM, an
    # iron-core motor's winding inductance puts it at the low end; first-order lag
    current_loop_bandwidth_hz: 1000.0
    current_loop_order: 1

studies:
  table1: {enabled: true, lengths: [0.33, 0.43, 0.53], trajectory: step}
  table2: {enabled: true, trajectory: pulses}
  table3: {enabled: true, trajectory: pulses}
  table4: {enabled: true, trajectory: pulses}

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
  # Eq. 17 alone is set by the travel time of a saturated move: its LTI optimum at r = 10
  # and 20 mm does not reach the reference (end-of-move error 2.7 % and 21.7 % with this
  # drive; 16 and 20 mm without it), while gains of the study that reach it exist on the
  # same beams (configs/paper-tracking.yaml keeps eq. 17; benchmarks/cross_gains.py).
  objective: move_and_settle
  settle_window: 0.5                  # the second half of each plateau: the dwell
  # M_S <= verdict.ms_limit (the 6 dB modulus margin) of the drive's loop at every frozen
  # length, in the tuning (cddopt.tuning.RobustnessPenalty, its hinge 1 % inside the
  # limit): on the objective alone LM ends, with the drive in the loop, at loops only a
  # delay-free model runs (Table I l = 0.53 m: M_S 2.13, PM 41 deg; the interpolated
  # schedules through such designs at 12 and 20 mm: M_S 2.23, 2.03)
  ms_penalty: true

output:
  directory: results/{name}
  cache: .cddopt-cache
jobs: 2
