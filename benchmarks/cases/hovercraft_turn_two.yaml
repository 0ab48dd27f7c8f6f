description: >-
  Hovercraft, two-segment left turn (w = 0.6 rad/s); a small sphere on the outside of the
  turn 1.6 s in (segment 1), its edge 5.5 cm from the reference - a hard
  case: close to the reference, decided in the second segment through the chained flow
  (near the threshold)
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.0, 0.6], [1.0, 0.0, 0.6]]
steps_per_segment: 50
obstacles:
  - {center: [1.456, 0.6421, 1.0], radius: 0.05}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 10000000
  seed: 2026
  total_risk: 0.0001217
  standard_error: 4.93e-06
  segment_risks: [0, 0.0001217]
  collision_probability: 7.16e-05
  collisions: 716
  collision_interval_95: [6.645e-05, 7.704e-05]
