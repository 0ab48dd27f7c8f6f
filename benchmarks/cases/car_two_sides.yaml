description: >-
  Car, fast straight reference; two obstacles early on opposite sides (left 0.35 m at 0.3 s,
  right 0.24 m at 0.6 s), each about half of the risk - two separate rare corners of the
  support, opposite in e_y
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.2, 0.0], [1.2, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.36, 0.4476], radius: 0.1}
  - {center: [0.72, -0.3192], radius: 0.08}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 7000000
  seed: 2026
  total_risk: 0.0003281
  standard_error: 1.51e-05
  segment_risks: [0.0003281, 0]
  collision_probability: 8.343e-05
  collisions: 584
  collision_interval_95: [7.68e-05, 9.048e-05]
