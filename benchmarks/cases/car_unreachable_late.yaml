description: >-
  Car, straight then a left turn; an obstacle 0.25 m (edge) right of the reference at 1.7 s
  (segment 1), where the worst case of the contracted tube is 0.12 m - close to the route but
  never reachable (about 13 cm beyond the worst case of the support); the reach pre-filter
  removes it - probability exactly 0
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.3]]
steps_per_segment: 50
obstacles:
  - {center: [1.7639, -0.2516], radius: 0.08}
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
