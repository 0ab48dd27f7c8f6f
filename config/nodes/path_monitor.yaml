# density_planner_ros path_monitor: the collision risk of any nav_msgs/Path on any
# nav_msgs/OccupancyGrid.
# Generated from PathMonitorParameters (density_planner_ros/nodes/path_monitor.py) by
# tools/node_params.py: change the dataclass, then run the tool; test/test_node_parameters.py
# fails when this file and the dataclass differ.
/**/path_monitor:
  ros__parameters:
    # Shipped robot, the older spelling of robot (used where robot is empty) (one of: car,
    #   hovercraft; read-only)
    system: car
    # Robot: a name of config/robots/ or a robot file (docs/robots.md); selects the
    #   kinematics, controller, checkpoint and state/control layout; empty: system (read-
    #   only)
    robot: ''
    # Flow checkpoint (.pt); empty: the shipped checkpoint of the chosen flow (read-only)
    checkpoint: ''
    # Flow model: network (shipped all-steps checkpoint), paper-network (the paper's time-
    #   input network) or exact (the true closed loop, for validation) (one of: network,
    #   paper-network, exact; read-only)
    flow: network
    # Risk estimator; empty = the core default (importance) (one of: "", barycentric,
    #   barycentric_joint, importance, monte_carlo, nearest, reach; read-only)
    estimator: ''
    # Initial samples pushed through the flow per estimate (importance, monte_carlo: more
    #   than 16384 are counted on every core the process may use) (10 .. 1e+07; read-only)
    samples: 1000
    # Points drawn inside the reachable hull per step (barycentric, nearest) (100 .. 1e+07;
    #   read-only)
    hull_samples: 20000
    # Seed of the estimator's sampling (0 .. 2.14748e+09; read-only)
    seed: 0
    # Plan risk threshold gamma: safe when the upper bound of the Eq. 3 risk <= gamma (0 ..
    #   1)
    threshold: 0.0001
    # Confidence of the one-sided upper bounds that safety is decided on (0.5 .. 0.999999;
    #   read-only)
    confidence: 0.95
    # Obstacle inflation for the flow model's position error: auto (the checkpoint's
    #   calibrated per-step bound; 0 for the exact flow) or metres as text, e.g. '0.005'
    #   (read-only)
    model_margin: auto
    # Point estimates of the samples inside an inflated obstacle from the true closed loop
    #   (importance, monte_carlo; the network screens, the model decides); the bounds hold
    #   either way (read-only)
    resimulate: true
    # Robot radius against the occupancy grid: a sample collides when the disc of this
    #   radius around it touches an occupied cell (0 for a Nav2 costmap, already inflated:
    #   its 99 cells mark the inscribed radius) [m] (0 .. 5)
    footprint_radius: 0.0
    # OccupancyGrid value at or above which a cell is occupied (Nav2: 100 lethal, 99
    #   inscribed; map_server: 100) (1 .. 100)
    occupied_threshold: 99
    # What unknown cells (-1) and positions outside the grid count as: occupied (a safety
    #   checker's choice) or free (one of: occupied, free)
    unknown: occupied
    # Time the path by its poses' stamps when they increase (all equal: the speed profile);
    #   false: always the speed profile
    use_stamps: true
    # Longest reference accepted [segments of the network horizon] (1 .. 1000)
    max_segments: 200
    # A path must start within this distance of the localisation estimate [m] (0 .. 10000)
    start_tolerance: 0.5
    # ... and within this heading of it (a Nav2 path's first pose often keeps the goal's or
    #   the path's heading) [rad] (0 .. 3.14159)
    start_heading_tolerance: 1.0
    # Cruise speed of a path without stamps (at most the car's speed limit) [m/s] (0.01 ..
    #   100)
    speed_nominal_speed: 0.5
    # Largest speed change along a path without stamps [m/s^2] (0.01 .. 100)
    speed_max_acceleration: 0.5
    # Fraction of the turn-rate limit the speed profile may use on curves (v <= fraction x
    #   omega limit / curvature); the rest is room for the segment fit (0.05 .. 1)
    speed_turn_rate_fraction: 0.8
    # Largest distance allowed between the reference and the path polyline, and between each
    #   segment's end and its target on the path [m] (0.001 .. 10)
    speed_max_deviation: 0.1
    # Speed at the path's start (0: from rest), at most nominal_speed [m/s] (0 .. 100)
    speed_start_speed: 0.0
    # Speed at the path's end (0: to rest), at most nominal_speed [m/s] (0 .. 100)
    speed_end_speed: 0.0
    # map_server map (YAML file or shipped name, config/maps/) to check against, loaded at
    #   configure and published on map; empty: the grid on costmap_topic (read-only)
    map: ''
    # nav_msgs/Path topic to check (Nav2's planner_server: plan) (read-only)
    path_topic: plan
    # nav_msgs/OccupancyGrid topic (a Nav2 costmap or a map_server map; transient local);
    #   not read when map is given (read-only)
    costmap_topic: global_costmap/costmap
    # Localisation estimate topic; empty: the config's default uncertainty around each
    #   path's first pose (read-only)
    pose_topic: amcl_pose
    # Message type of pose_topic (one of: pose_with_covariance, odometry; read-only)
    pose_type: pose_with_covariance
    # Samples drawn in the markers' reachable set; 0 = no reachable set (0 .. 100000)
    marker_samples: 150
    # Draw the reachable set every this many steps (1 .. 1000)
    marker_stride: 5
    # Publish /diagnostics this often [s]; 0 = never (0 .. 3600; read-only)
    diagnostics_period: 1.0
