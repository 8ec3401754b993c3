# The FTISS law (alpha 0.5) against alpha = 1 and ke = 0 on Figure 4's hexagon (leaders moving
# at [0.1, 0.1, 0] m/s), over 20 shared random draws: disturbance magnitude uniform in
# [0.5, 2.0] m/s (the paper's |[-1, -1, 0]| = 1.41), a random horizontal direction per
# follower, random yaw frames and a 5 cm initial perturbation. 60 runs of 30 s at dt 0.002.
name: compare_fig4_hexagon_2d
base: ../paper/fig4_hexagon_2d.yaml
duration: 30.0
dt: 0.002
variants:
  ftiss: {alpha: 0.5}
  linear: {alpha: 1.0}
  no_estimate: {ke: 0.0}
random:
  n: 20
  seed: 7
  disturbance_magnitude: {uniform: [0.5, 2.0]}
  disturbance_direction: random
  frames_seed: random
  initial_std: 0.05
