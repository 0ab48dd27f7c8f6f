description: >-
  Car, drives 0.8 m and stops (v_ref = 0 in segment 1); an obstacle straight ahead, its edge
  4.7 cm beyond the stopping point - reached along the path by the cars ahead of the
  reference (longitudinal error, then the disturbance-driven offset d_v / k1 while
  waiting); a colliding car stays inside for many steps, so the Eq. 3 risk is several times
  the touch probability (both segments)
system: car
start: [0.0, 0.0, 0.0]
controls: [[0.8, 0.0], [0.0, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.9473, 0.0], radius: 0.1}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 1000000
  seed: 2026
  total_risk: 0.003695
  standard_error: 0.00015
  segment_risks: [0.001004, 0.002691]
  collision_probability: 0.000977
  collisions: 977
  collision_interval_95: [0.0009167, 0.00104]
