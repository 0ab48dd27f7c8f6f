description: Hovercraft, sphere beyond the reachable support - probability exactly zero
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.2, 0.0], [1.0, 0.0, 0.2]]
steps_per_segment: 50
obstacles:
  - {center: [0.5, 0.5, 1.1], radius: 0.1}
threshold: 1.0e-4
