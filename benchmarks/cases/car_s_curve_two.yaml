description: >-
  Car, S-curve (left, then right); one obstacle inside the first curve early (the smaller
  share) and one on the left of the second curve at 1.4 s (segment 1) - two obstacles, most of
  the risk decided in the second segment
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.3], [1.0, -0.3]]
steps_per_segment: 50
obstacles:
  - {center: [0.3489, 0.4396], radius: 0.1}
  - {center: [1.3465, 0.3908], radius: 0.08}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 1000000
  seed: 2026
  total_risk: 0.003908
  standard_error: 0.000147
  segment_risks: [0.000556, 0.003352]
  collision_probability: 0.001156
  collisions: 1156
  collision_interval_95: [0.00109, 0.001225]
