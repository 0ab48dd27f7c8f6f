description: >-
  Hovercraft, level straight reference; a small sphere 1.8 s in (segment 1), centred 10 cm
  left of and 3 cm above the reference, its surface 5.6 cm from it, a few cm beyond the tube
  the disturbances leave - decided in the second segment by the contracted initial error's
  tail
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [1.8, 0.1012, 1.03], radius: 0.05}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 20000000
  seed: 2026
  total_risk: 2e-05
  standard_error: 1.4e-06
  segment_risks: [0, 2e-05]
  collision_probability: 1.185e-05
  collisions: 237
  collision_interval_95: [1.039e-05, 1.346e-05]
