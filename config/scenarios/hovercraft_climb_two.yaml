description: Hovercraft, climbing left turn then level, one sphere early inside the turn, one in segment 1 reached through the disturbances
system: hovercraft
start: [0.0, 0.0, 1.0, 0.0]
controls: [[1.0, 0.3, 0.3], [1.0, 0.3, 0.3], [1.5, 0.0, 0.0]]
steps_per_segment: 50
obstacles:
  - {center: [0.261, 0.4409, 1.14], radius: 0.15}
  - {center: [1.6605, 0.1414, 1.48], radius: 0.2}
threshold: 1.0e-4
