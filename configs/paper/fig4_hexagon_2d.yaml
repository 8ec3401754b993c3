# Cheah & Deghat, section 5 (Figure 4): 2D, leaders 1 and 2 moving at v* = [0.1, 0.1, 0] m/s,
# a regular hexagon of side 1 m, w_i = [-1, -1, 0] on every follower, kp 1, ke 0.5, alpha 0.5, 30 s.
# The paper gives neither the rod height nor the graph. Our choices: h_c = 0.15 m (the height its
# experiment uses) and a minimally rigid graph with 2n - 3 = 9 edges: the hexagon's six sides plus
# the fan from leader 2 (chords 2-4, 2-5, 2-6). Elevation-angle rigidity is local: a zig-zag
# triangulation (1-3, 3-6, 4-6) or the fan from 1 also pass Lemma 1 but, from the paper's start
# in this wind, converge to a flipped realisation with every edge error zero and the shape ~1 m
# off (docs/reproducing-the-paper.md); the fan from 2 reaches the regular hexagon.
name: fig4_hexagon_2d
formation:
  dimension: 2
  rho: 0.15
  agents: [1, 2, 3, 4, 5, 6]
  leaders: [1, 2]
  edges: [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1], [2, 4], [2, 5], [2, 6]]
  desired:
    shape:
      1: [0.5, 0.8660254037844386]
      2: [-0.5, 0.8660254037844386]
      3: [-1.0, 0.0]
      4: [-0.5, -0.8660254037844386]
      5: [0.5, -0.8660254037844386]
      6: [1.0, 0.0]
control: {kp: 1.0, ke: 0.5, alpha: 0.5}
leaders_motion:
  - {from: 0.0, velocity: [0.1, 0.1, 0.0]}
simulation:
  model: kinematic
  duration: 30.0
  dt: 0.001
  initial:
    1: [0.5, 0.5, 0]
    2: [-0.5, 0.5, 0]
    3: [-1.5, 0, 0]
    4: [-0.8, -0.9, 0]
    5: [0.7, -0.8, 0]
    6: [1.7, 0, 0]
  disturbance: {3: [-1, -1, 0], 4: [-1, -1, 0], 5: [-1, -1, 0], 6: [-1, -1, 0]}
  local_frames: random
  seed: 1
