description: >-
  Hovercraft, straight, then a climbing left turn; two small spheres, both in segment 1:
  one left of the reference at 1.3 s, one below it at 1.8 s - two obstacles decided in the
  second segment, in different directions (lateral, vertical)
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.0, 0.0], [1.0, 0.2, 0.4]]
steps_per_segment: 50
obstacles:
  - {center: [1.28, 0.1773, 1.06], radius: 0.06}
  - {center: [1.7869, 0.1238, 1.0659], radius: 0.06}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 4000000
  seed: 2026
  total_risk: 0.0003203
  standard_error: 1.37e-05
  segment_risks: [0, 0.0003203]
  collision_probability: 0.0001865
  collisions: 746
  collision_interval_95: [0.0001734, 0.0002004]
