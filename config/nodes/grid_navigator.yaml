# density_planner_ros grid_navigator: the office demo's stand-in for Nav2 (map, planner, repair).
/**/grid_navigator:
  ros__parameters:
    world: ""                          # "" = the shipped car_office world (set by the demo)
    clearance: 0.2                     # m from occupied cells (footprint 0.15 + margin)
    clearance_weights: [0.0, 2.0, 5.0, 10.0]   # tried in turn while the monitor says unsafe
    spacing: 0.1                       # m between poses
