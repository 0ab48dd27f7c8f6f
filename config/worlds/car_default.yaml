description: Car, 6 m straight ahead past two discs, the first one on the direct line
system: car
start: [0.0, 0.0, 0.0]          # x [m], y [m], theta [rad]
goal: [6.0, 0.0]                # goal position x, y [m]
goal_tolerance: 0.3             # m: the goal counts as reached inside this radius
segments: 8                     # first plan: 8 segments x 50 steps x 0.02 s = 8 s
steps_per_segment: 50
obstacles:
  - {center: [2.5, 0.1], radius: 0.4}
  - {center: [4.5, -0.5], radius: 0.35}
# initial_std and disturbance_bounds: the defaults of config/car.yaml
threshold: 1.0e-4
