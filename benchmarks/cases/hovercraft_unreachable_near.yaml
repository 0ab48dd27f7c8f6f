description: >-
  Hovercraft, climbing straight then a left turn; a sphere 0.7 m (edge) left of the path
  0.1 s in, inside the estimator's widened reach pre-filter but about 15 cm beyond the worst
  case of the 5-sigma support (sampled corners and faces) - probability exactly 0
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.2, 0.0], [1.0, 0.0, 0.4]]
steps_per_segment: 50
obstacles:
  - {center: [0.1, 0.8, 0.92], radius: 0.1}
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
