# density_planner_ros path_monitor: the collision risk of nav_msgs/Path on nav_msgs/OccupancyGrid
# (the probabilistic counterpart of Nav2's collision monitor; docs/nav2_monitor.md).
/**/path_monitor:
  ros__parameters:
    path_topic: plan                       # Nav2's planner_server output
    costmap_topic: global_costmap/costmap  # or local_costmap/costmap, or map (map_server)
    pose_topic: amcl_pose                  # "" = the config's default uncertainty
    pose_type: pose_with_covariance        # pose_with_covariance (AMCL) | odometry
    footprint_radius: 0.0                  # m; 0 for a Nav2 costmap (already inflated), the robot radius for a map
    occupied_threshold: 99                 # Nav2: 100 lethal, 99 inscribed; map_server: 100
    unknown: occupied                      # unknown cells and outside the grid: occupied | free
    use_stamps: true                       # increasing pose stamps time the path; equal: the speed profile
    speed_nominal_speed: 0.5               # m/s, untimed paths
    speed_max_acceleration: 0.5            # m/s^2
    speed_turn_rate_fraction: 0.8          # of the omega limit
    speed_max_deviation: 0.1               # m: the reference must stay this close to the path
    speed_start_speed: 0.0                 # m/s
    speed_end_speed: 0.0                   # m/s
    max_segments: 200                      # 1 s segments
    start_tolerance: 0.5                   # m from the localisation estimate
    start_heading_tolerance: 1.0           # rad
    checkpoint: ""
    flow: network
    estimator: ""                          # importance (default) | monte_carlo: the grid-capable ones
    samples: 1000
    hull_samples: 20000
    seed: 0
    threshold: 0.0001
    confidence: 0.95
    model_margin: auto
    resimulate: true
    marker_samples: 150
    marker_stride: 5
    diagnostics_period: 1.0
