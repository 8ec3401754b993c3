# Cheah & Deghat, section 5, the Crazyflie experiment (Figure 6): an equilateral triangle, two
# leaders moving at a constant common speed that change direction at t = 9 s and t = 19 s, one
# follower, virtual rods h_c = 0.15 m, kp 0.2, ke 0.1, alpha 0.5.
# The paper gives neither the triangle's side, the leaders' speed and headings, the follower's
# start nor the disturbance. Our choices: side 1 m; 0.05 m/s along +x, then +y, then -x; the
# follower starts 0.5 m from its goal; a constant disturbance of [0.1, -0.1, 0] m/s (the order of
# the drift a Crazyflie shows in still air); 30 s.
name: experiment_triangle_2d
formation:
  dimension: 2
  rho: 0.15
  agents: [1, 2, 3]
  leaders: [1, 2]
  edges: complete
  desired:
    shape: {1: [0.0, 0.0], 2: [1.0, 0.0], 3: [0.5, 0.8660254037844386]}
control: {kp: 0.2, ke: 0.1, alpha: 0.5}
leaders_motion:
  - {from: 0.0, velocity: [0.05, 0.0, 0.0]}
  - {from: 9.0, velocity: [0.0, 0.05, 0.0]}
  - {from: 19.0, velocity: [-0.05, 0.0, 0.0]}
simulation:
  model: kinematic
  duration: 30.0
  dt: 0.001
  initial: {1: [0.0, 0.0, 0], 2: [1.0, 0.0, 0], 3: [0.1, 0.6, 0]}
  disturbance: {3: [0.1, -0.1, 0]}
  local_frames: random
  seed: 3
