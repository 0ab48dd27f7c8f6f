# density_planner_ros risk_estimator: collision risk of reference trajectories from the learned
# density.
# Generated from RiskEstimatorParameters (density_planner_ros/nodes/risk_estimator.py) by
# tools/node_params.py: change the dataclass, then run the tool; test/test_node_parameters.py
# fails when this file and the dataclass differ.
/**/risk_estimator:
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
    # Check every /reference_trajectory and publish /risk_report
    report_on_topic: true
    # Samples drawn in the markers' reachable set; 0 = no reachable set (0 .. 100000)
    marker_samples: 150
    # Draw the reachable set every this many steps (1 .. 1000)
    marker_stride: 5
    # Also publish /risk_markers for /estimate_risk requests
    markers_on_service: false
    # Longest trajectory accepted [segments] (1 .. 1000)
    max_segments: 200
    # Frame of reports and markers; every input (plan, scenario, state estimate, initial
    #   state) must be in it (an empty frame_id counts as this one)
    frame_id: map
    # Most segments x obstacles of one check (service and topic); more are refused at once
    #   with one line: it bounds the time one check holds the node (1 .. 10000)
    max_pairs: 2000
    # A plan must start within this distance of the state it is judged from (the latest
    #   /state_estimate; a request's initial_state) [m] (0 .. 10000)
    start_tolerance: 0.5
    # ... and within this heading of it [rad] (0 .. 3.14159)
    start_heading_tolerance: 0.5
    # A state estimate, plan or report stamped more than this before now is stale and
    #   refused; an unstamped one (stamp 0) counts from its arrival [s] (0.001 .. 1e+06)
    max_age: 5.0
    # Allowance for clock skew: stamps up to this far after now are accepted, later ones
    #   refused [s] (0 .. 3600)
    future_tolerance: 0.5
    # /estimate_risk requests that may wait (DDS history depth of the service and the node's
    #   own backlog); beyond it a request is answered at once as busy (1 .. 10000; read-
    #   only)
    service_queue_depth: 200
    # Publish /diagnostics this often [s]; 0 = never (0 .. 3600; read-only)
    diagnostics_period: 1.0
