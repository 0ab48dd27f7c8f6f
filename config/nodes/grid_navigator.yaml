# density_planner_ros grid_navigator: the office demo's stand-in for a Nav2 stack
# (core/executive/grid_navigator.py).
# Generated from GridNavigatorParameters (density_planner_ros/nodes/grid_navigator.py) by
# tools/node_params.py: change the dataclass, then run the tool; test/test_node_parameters.py
# fails when this file and the dataclass differ.
/**/grid_navigator:
  ros__parameters:
    # Shipped robot, the older spelling of robot (used where robot is empty) (one of: car,
    #   hovercraft; read-only)
    system: car
    # Robot: a name of config/robots/ or a robot file (docs/robots.md); selects the
    #   kinematics, controller, checkpoint and state/control layout; empty: system (read-
    #   only)
    robot: ''
    # World file with a map (start, goal, grid); empty: the shipped car_office world (read-
    #   only)
    world: ''
    # Clearance of the planned paths from occupied cells (the footprint plus a margin) [m]
    #   (0 .. 5)
    clearance: 0.2
    # Clearance-cost weights tried in turn while the path monitor reports the path unsafe
    #   (0: the shortest path)
    clearance_weights: [0.0, 2.0, 5.0, 10.0]
    # Pose spacing of the planned paths [m] (0.01 .. 1)
    spacing: 0.1
