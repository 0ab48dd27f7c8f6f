description: >-
  Car, straight then a left turn; an obstacle 0.75 m (edge) right of the path at 0.3 s,
  inside the estimator's widened reach pre-filter but about 15 cm beyond the worst case of
  the 5-sigma support (sampled corners and faces) - probability exactly 0
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.3]]
steps_per_segment: 50
obstacles:
  - {center: [0.3, -0.85], radius: 0.1}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 1000000
  seed: 2026
  total_risk: 0
  standard_error: 0
  segment_risks: [0, 0]
  collision_probability: 0
  collisions: 0
  collision_interval_95: [0, 3.689e-06]
