# Co-design on the paper's study: the sequential designs of configs/paper.yaml first
# (Tables I-IV, unchanged), then the direct strategy. Every value is SI.
name: codesign
extends: paper
description: >-
  The direct strategy on the paper study: beam radius and LTI / LPV PID gains chosen
  together by NSGA-II (accuracy, control effort, beam mass), seeded with the paper's
  sequential designs (catalogue x LM).

# The direct strategy (da Silva, Bruls, Desmet, Van Brussel, Mechatronics 2009): radius
# and gains optimised together, after the sequential designs above (Tables II and IV).
codesign:
  controllers: [lti, lpv]             # one front each: does scheduling buy a thinner beam?
  trajectory: pulses                  # the Tables II-IV trajectory (l sweeps 0.53 -> 0.33 m)
  # 8-24 mm: the design space's radii (first mode ~25 Hz at 0.53 m for 8 mm);
  # 1 mm on the radius is the 2 mm diameter step of the common ground steel bar sizes: at
  # most 17 beam models (FE -> CB -> fit, ~0.5 s each), 4x finer than the catalogue
  radius: {kind: snapped, min: 0.008, max: 0.024, step: 0.001}
  force_limit: null                   # the 2 kN motor of the paper study for every design
  # accuracy, control effort (the follow-up's trade-off) and the beam's mass (kg). Not
  # `settle`: on these 0.2 s plateaus no design settles every move into the 50 um band
  # (measured with the drive, 2026-12-17: 0 of 61 front designs, 0 of the 12 pulse-train
  # sequential designs; infinite for all, it would rank nothing; README "Co-design")
  objectives: [rms_error, rms_force, beam_mass]
  robust: false
  population: 32                      # 8 sequential designs + 24 from a Latin hypercube
  generations: 40                     # the hypervolume table: still rising slowly at 40
  seed: 1
  sequential: true
