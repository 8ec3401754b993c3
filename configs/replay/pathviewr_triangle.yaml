# Replay of the real Motive 1.23 export shared/data/motive/pathviewr_motive_1.23_3bodies.csv
# (three rigid bodies filmed in a flight tunnel, not drones): we pretend device02 and device03
# are leaders and device05 a follower of a 2D triangle, to exercise replay on a real take with
# lost frames. Run: swarm replay ../shared/data/motive/pathviewr_motive_1.23_3bodies.csv \
#                   --scenario configs/replay/pathviewr_triangle.yaml --out runs/replay
name: pathviewr_triangle
formation:
  dimension: 2
  rho: 0.15
  agents: [1, 2, 3]
  leaders: [1, 2]
  edges: complete
  desired:
    distances: {"1-2": 0.3, "1-3": 0.3, "2-3": 0.3}
control: {kp: 0.2, ke: 0.1, alpha: 0.5}
mocap:
  type: motive_csv
  bodies: {1: device02, 2: device03, 3: device05}
  up_axis: y
  max_speed: 8.0
