description: >-
  Car, straight then a left turn; a small obstacle on the outside of the turn 1.6 s in
  (segment 1), its edge 6.6 cm from the reference - close to the reference, decided in the
  second segment by the chained flow (near the threshold)
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.5]]
steps_per_segment: 50
obstacles:
  - {center: [1.6257, -0.0241], radius: 0.05}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 6000000
  seed: 2026
  total_risk: 0.000156
  standard_error: 7.59e-06
  segment_risks: [0, 0.000156]
  collision_probability: 8.4e-05
  collisions: 504
  collision_interval_95: [7.683e-05, 9.166e-05]
