description: >-
  Car, 6 m ahead past two discs. The first sits just beside the direct line, 0.9 m from the
  start: the nominal NLP plan (reference_planner inflate 0.1 m) passes it while the start-up
  uncertainty is still wide, so its risk bound exceeds the threshold and Algorithm 1 repairs
  it before the robot moves; the second is passed after the estimate has converged.
system: car
start: [0.0, 0.0, 0.0]          # x [m], y [m], theta [rad]
goal: [6.0, 0.0]                # goal position x, y [m]
goal_tolerance: 0.3             # m: the goal counts as reached inside this radius
segments: 8                     # first plan: 8 segments x 50 steps x 0.02 s = 8 s
steps_per_segment: 50
obstacles:
  - {center: [0.9, 0.2], radius: 0.25}
  - {center: [4.5, -0.5], radius: 0.35}
# initial_std and disturbance_bounds: the defaults of config/car.yaml
threshold: 1.0e-4
