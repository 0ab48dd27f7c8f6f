description: >-
  Hovercraft, descending right turn then level; a larger sphere right of and below the path
  0.2 s in - the high-risk end of the range
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, -0.3, -0.4], [1.0, 0.0, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.1667, -0.4205, 0.84], radius: 0.15}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 1000000
  seed: 2026
  total_risk: 0.006111
  standard_error: 0.000217
  segment_risks: [0.006111, 0]
  collision_probability: 0.000943
  collisions: 943
  collision_interval_95: [0.0008838, 0.001005]
