description: Hovercraft, climb 1.5 m while flying 5 m past two spheres, the first on the direct line
system: hovercraft
start: [0.0, 0.0, 0.0, 0.0]     # x, y, z [m], theta [rad]
goal: [5.0, 1.0, 1.5]           # goal position x, y, z [m]
goal_tolerance: 0.3
segments: 8
steps_per_segment: 50
obstacles:
  - {center: [2.5, 0.5, 0.75], radius: 0.45}
  - {center: [4.0, 0.4, 1.5], radius: 0.3}
threshold: 1.0e-4
