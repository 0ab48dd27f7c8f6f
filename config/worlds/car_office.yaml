description: >-
  Car on the office floor (config/maps/office.yaml, 20 m x 20 m at 0.05 m): from a room
  through its 1.1 m doorway into the corridor and through another doorway into the room
  opposite. The shortest path on the grid cuts the first doorway's jamb while the start-up
  uncertainty is still wide, so the path monitor reports it unsafe and the navigator
  re-plans with a clearance cost (density-planner demo --map office).
system: car
start: [5.4, 7.2, 0.5]          # x [m], y [m], theta [rad]
goal: [9.0, 12.5]
goal_tolerance: 0.3
segments: 12
steps_per_segment: 50
map: ../maps/office.yaml        # relative to this file
footprint_radius: 0.15          # m: the robot's radius against the grid
threshold: 1.0e-4
