description: Hovercraft, level straight reference, one sphere beside the path early in segment 0
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.4, -0.36, 1.0], radius: 0.12}
threshold: 1.0e-4
