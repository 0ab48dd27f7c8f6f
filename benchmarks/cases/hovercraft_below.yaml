description: >-
  Hovercraft, level straight then climbing; a sphere 0.18 m (edge) below the path 0.4 s in -
  decided mainly by the vertical error e_z, a rare tail in a coordinate the car lacks
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.0, 0.0], [1.0, 0.2, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.4, 0.0, 0.6955], radius: 0.12}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 7000000
  seed: 2026
  total_risk: 0.0003796
  standard_error: 1.96e-05
  segment_risks: [0.0003796, 0]
  collision_probability: 6.629e-05
  collisions: 464
  collision_interval_95: [6.039e-05, 7.26e-05]
