description: >-
  Hovercraft, climbing left turn then climbing straight; a sphere above-left of the path
  early (segment 0) and one right of the reference at 1.4 s (segment 1), about equal
  shares - two obstacles, one per segment
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.3, 0.2], [1.0, 0.3, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.2755, 0.4129, 1.19], radius: 0.12}
  - {center: [1.421, 0.0025, 1.42], radius: 0.1}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 2000000
  seed: 2026
  total_risk: 0.001976
  standard_error: 7.17e-05
  segment_risks: [0.000952, 0.001024]
  collision_probability: 0.000513
  collisions: 1026
  collision_interval_95: [0.0004821, 0.0005454]
