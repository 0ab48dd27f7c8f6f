description: >-
  Hovercraft, level straight reference; a sphere 0.41 m (edge) left of the path 0.12 s in,
  where the initial error is still large - the colliding initial states lie on the rim of
  the 5-sigma support in a 7-dimensional initial space
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.12, 0.5091, 1.0], radius: 0.1}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 20000000
  seed: 2026
  total_risk: 2.475e-05
  standard_error: 2.47e-06
  segment_risks: [2.475e-05, 0]
  collision_probability: 5.9e-06
  collisions: 118
  collision_interval_95: [4.884e-06, 7.066e-06]
