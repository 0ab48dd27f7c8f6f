description: >-
  Hovercraft, climb 1.5 m while flying 5 m past two spheres. The first sits low beside the
  direct line, 0.6 m from the start: the nominal NLP plan (reference_planner inflate 0.1 m)
  passes it within the first second, while the start-up uncertainty is still wide, so its
  risk bound exceeds the threshold and Algorithm 1 repairs it before the robot moves; the
  second is passed at the top of the climb.
system: hovercraft
start: [0.0, 0.0, 0.0, 0.0]     # x, y, z [m], theta [rad]
goal: [5.0, 1.0, 1.5]           # goal position x, y, z [m]
goal_tolerance: 0.3
segments: 8
steps_per_segment: 50
obstacles:
  - {center: [0.6, 0.15, 0.05], radius: 0.2}
  - {center: [4.0, 0.4, 1.5], radius: 0.3}
threshold: 1.0e-4
