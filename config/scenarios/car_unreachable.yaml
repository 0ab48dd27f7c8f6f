description: Car, obstacle beyond the reachable support (the contracted 5-sigma support + radius) - probability exactly zero
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.3]]
steps_per_segment: 50
obstacles:
  - {center: [1.0, -0.45], radius: 0.1}
threshold: 1.0e-4
