# Figure 3's tetrahedron (configs/paper/fig3_tetrahedron_3d.yaml: same graph, r_c, start and
# seed) flown on simulated Crazyflie 2.1s (model quadrotor: the SITL's 6-DoF physics and onboard
# PID cascade, docs/sweeps.md "The quadrotor model"), with three changes, each because of the vehicle:
# - gains kp 0.05, ke 0.05 (the paper: 0.5, 0.1). At the paper's gains the linearised formation's
#   fastest mode is 13.9 1/s, above what the Crazyflie's velocity loop (omega_n ~ 5 rad/s) can follow:
#   the quadrotors oscillate with edge errors of 10-20 cm instead of converging. At kp 0.05 that mode
#   is 1.4 1/s.
# - disturbance |w_i| = 0.35 m/s (the paper's [2, 2, 2] scaled by 0.1), realised as an onboard
#   velocity-estimate bias -w_i; plus a draughty lab: 0.3 m/s mean wind and Dryden turbulence.
# - yaw-only local frames (a follower's frame is its heading frame) and the floor 2 m below z = 0
#   (the law is translation-invariant; follower 4 swings down to z ~ -0.9 m on the way).
name: fig3_tetrahedron_3d_quadrotor
formation:
  dimension: 3
  rho: 0.1
  agents: [1, 2, 3, 4]
  leaders: [1, 2]
  edges: complete
  desired:
    shape:
      1: [-0.5, 0.0, 0.0]
      2: [0.5, 0.0, 0.0]
      3: [0.0, 0.8660254037844386, 0.0]
      4: [0.0, 0.28867513459481287, 0.816496580927726]
control: {kp: 0.05, ke: 0.05, alpha: 0.5}
simulation:
  model: quadrotor
  duration: 40.0
  dt: 0.001                      # physics step (1 kHz)
  initial: {1: [-0.5, 0, 0], 2: [0.5, 0, 0], 3: [-0.1, -0.1, 0.8], 4: [-0.2, 0.9, 0.5]}
  disturbance: {3: [0.2, 0.2, 0.2], 4: [0.2, 0.2, 0.2]}
  local_frames: random_yaw       # what `random` gives the quadrotor model; the kinematic model too
  seed: 1
  quadrotor:
    control_rate: 100            # Hz
    floor: -2.0
    wind: {mean: [0.3, 0.0, 0.0], sigma: [0.2, 0.2, 0.1], length_scales: [10.0, 10.0, 3.0]}
