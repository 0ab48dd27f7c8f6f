description: >-
  Car, fast straight then a left turn; a larger obstacle 0.25 m (edge) right of the path
  0.24 s in - the common, high-risk end of the range
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.5, 0.0], [1.0, 0.6]]
steps_per_segment: 50
obstacles:
  - {center: [0.36, -0.4029], radius: 0.15}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 1000000
  seed: 2026
  total_risk: 0.008317
  standard_error: 0.000221
  segment_risks: [0.008317, 0]
  collision_probability: 0.001714
  collisions: 1714
  collision_interval_95: [0.001634, 0.001797]
