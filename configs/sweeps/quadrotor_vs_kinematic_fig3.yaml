# The kinematic model against the quadrotor model (simulated Crazyflies in a draughty lab) on
# Figure 3's tetrahedron at Crazyflie-compatible gains (configs/paper/fig3_tetrahedron_3d_quadrotor.yaml),
# for the FTISS law and its two baselines, over 5 random draws shared by every model and law:
# |w_i| uniform in [0.1, 0.5] m/s in a random direction per follower, random yaw frames (the same
# for both models: the base says random_yaw), a 5 cm perturbation of the followers' starts.
# 2 models x 3 laws x 5 draws = 30 runs of 40 s; about 15 s on one core. docs/sweeps.md shows the results.
name: quadrotor_vs_kinematic_fig3
base: ../paper/fig3_tetrahedron_3d_quadrotor.yaml
duration: 40.0
dt: 0.001
sample_dt: 0.01
grid:
  model: [kinematic, quadrotor]
variants:
  ftiss: {alpha: 0.5}
  linear: {alpha: 1.0}
  no_estimate: {ke: 0.0}
random:
  n: 5
  seed: 7
  disturbance_magnitude: {uniform: [0.1, 0.5]}
  disturbance_direction: random
  frames_seed: random
  initial_std: 0.05
