description: >-
  Car, constant left curve over two segments; a small obstacle outside the curve 1.9 s in
  (segment 1), its edge 4.5 cm from the reference, where the spread is set by the disturbances and
  the contracted initial error (decided in the second segment)
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.4], [1.0, 0.4]]
steps_per_segment: 50
obstacles:
  - {center: [1.7908, 0.6119], radius: 0.05}
threshold: 1.0e-4
ground_truth:  # true-system Monte Carlo, benchmarks/risk_coverage.py --record-truth
  rollouts: 20000000
  seed: 2026
  total_risk: 2.46e-05
  standard_error: 1.42e-06
  segment_risks: [0, 2.46e-05]
  collision_probability: 1.75e-05
  collisions: 350
  collision_interval_95: [1.571e-05, 1.943e-05]
