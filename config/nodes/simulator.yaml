# density_planner_ros simulator: owns the world and the true robot (a ROS adapter of
# core.executive.simulator).
# Generated from SimulatorParameters (density_planner_ros/nodes/simulator.py) by
# tools/node_params.py: change the dataclass, then run the tool; test/test_node_parameters.py
# fails when this file and the dataclass differ.
/**/simulator:
  ros__parameters:
    # Shipped robot, the older spelling of robot (used where robot is empty) (one of: car,
    #   hovercraft; read-only)
    system: car
    # Robot: a name of config/robots/ or a robot file (docs/robots.md); selects the
    #   kinematics, controller, checkpoint and state/control layout; empty: system (read-
    #   only)
    robot: ''
    # World file (path or shipped name such as car_default); empty:
    #   config/worlds/<system>_default.yaml (read-only)
    world: ''
    # Simulated seconds per wall-clock second (1 = real time) (0.05 .. 100)
    rate: 1.0
    # child_frame_id of the Odometry messages and the robot's TF frame
    child_frame_id: base_link
    # Frame of /odom and the parent of child_frame_id in TF (map -> odom is the identity on
    #   /tf_static)
    odom_frame_id: odom
    # Seed of the true initial error, the disturbance and the estimate noise (0 ..
    #   2.14748e+09; read-only)
    seed: 0
    # Rate of /odom and /state_estimate [Hz of simulated time] (0.1 .. 500)
    publish_rate: 25.0
    # Segments of a verified plan executed beyond the current one before the next plan must
    #   have arrived (receding horizon); 0 = the whole plan (0 .. 1000)
    execute_segments: 1
    # Execute a plan only after a safe RiskReport with its plan_id arrives on
    #   /safe_risk_report
    require_safe_report: true
    # Risk threshold gamma a report must certify the plan for (every running total
    #   prefix_upper <= min(the report's threshold, this)) (0 .. 1)
    threshold: 0.0001
    # Estimate = true state + a draw of the estimate uncertainty (false: exact)
    estimate_noise: true
    # Error std of the state estimate after start-up, as a fraction of the world's initial
    #   error std (also its published covariance) (0.01 .. 1; read-only)
    estimate_std_scale: 0.5
    # Re-publish the holding event this often while holding [s] (0.1 .. 3600)
    hold_event_period: 2.0
    # While holding (after start-up), localise the robot at rest again after this long, then
    #   after twice, four times, ... as long: a new hold estimate with one batch of
    #   measurements per this long (std estimate_std_scale / sqrt(1 + 2^(k-1)) after the
    #   k-th); 0 = never [s] (0 .. 3600)
    relocalize_after: 10.0
    # Smallest error std of a hold's estimate after re-localising, as a fraction of the
    #   world's initial error std (0.01 .. 1; read-only)
    relocalize_floor: 0.1
    # Hold at least this long after start-up before executing any plan [s] (0 .. 3600)
    start_delay: 0.0
    # Frame of all published poses; plans and reports must be in it (an empty frame_id
    #   counts as this one)
    frame_id: map
    # A state estimate, plan or report stamped more than this before now is stale and
    #   refused; an unstamped one (stamp 0) counts from its arrival [s] (0.001 .. 1e+06)
    max_age: 5.0
    # Allowance for clock skew: stamps up to this far after now are accepted, later ones
    #   refused [s] (0 .. 3600)
    future_tolerance: 0.5
    # Publish /diagnostics this often [s]; 0 = never (0 .. 3600; read-only)
    diagnostics_period: 1.0
