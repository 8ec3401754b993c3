# Cheah & Deghat, section 5, first paragraph (Figure 3): 3D, two stationary leaders, a regular
# tetrahedron of edge 1 m on the complete graph K4, w_i = [2, 2, 2] on both followers.
# The paper does not give the ball radius r_c: we use 0.1 m (any r_c < 0.5 m keeps every desired
# elevation angle inside (0, pi/3); the effective gains scale with 1 / r_c, see docs/tuning.md).
name: fig3_tetrahedron_3d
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
control: {kp: 0.5, ke: 0.1, alpha: 0.5}
simulation:
  model: kinematic
  duration: 40.0
  dt: 0.001
  initial: {1: [-0.5, 0, 0], 2: [0.5, 0, 0], 3: [-0.1, -0.1, 0.8], 4: [-0.2, 0.9, 0.5]}
  disturbance: {3: [2, 2, 2], 4: [2, 2, 2]}
  local_frames: random
  seed: 1
