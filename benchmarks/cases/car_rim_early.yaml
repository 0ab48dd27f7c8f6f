description: >-
  Car, straight reference; one obstacle 0.43 m (4.3 sigma) beside the path 0.16 s in, where
  the initial error is still large - the colliding initial states lie on the rim of the
  5-sigma support, next to the truncation (below the threshold)
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.16, -0.5276], radius: 0.1}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 20000000
  seed: 2026
  total_risk: 1.92e-05
  standard_error: 2.25e-06
  segment_risks: [1.92e-05, 0]
  collision_probability: 4.3e-06
  collisions: 86
  collision_interval_95: [3.439e-06, 5.31e-06]
