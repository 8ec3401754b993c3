# The FTISS law (alpha 0.5) against the paper's two baselines (alpha = 1; ke = 0, no estimate)
# on Figure 3's tetrahedron, over 20 random draws shared by all three variants (paired):
# disturbance magnitude uniform in [0.5, 3.5] m/s (the paper's |[2, 2, 2]| = 3.46), a random
# unit direction per follower, random local frames and a 5 cm initial perturbation of the
# followers. 3 x 20 = 60 runs of 40 s at dt 0.002. docs/sweeps.md shows the results.
name: compare_fig3_tetrahedron_3d
base: ../paper/fig3_tetrahedron_3d.yaml
duration: 40.0
dt: 0.002
variants:
  ftiss: {alpha: 0.5}
  linear: {alpha: 1.0}
  no_estimate: {ke: 0.0}
random:
  n: 20
  seed: 7
  disturbance_magnitude: {uniform: [0.5, 3.5]}
  disturbance_direction: random
  frames_seed: random
  initial_std: 0.05
