description: Car, straight reference, one obstacle 2.5 sigma beside the path early in segment 0
system: car
start: [0.0, 0.0, 0.0]
controls: [[1.0, 0.0], [1.0, 0.0]]
steps_per_segment: 50
initial_std: [0.1, 0.1, 0.05]
disturbance_bounds: [0.05, 0.05]
obstacles:
  - {center: [0.4, -0.35], radius: 0.1}
threshold: 1.0e-4
