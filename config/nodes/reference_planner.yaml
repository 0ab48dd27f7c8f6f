# density_planner_ros reference_planner: the Appendix C NLP (CasADi + ipopt) as a ROS service
# and topic.
# Generated from ReferencePlannerParameters (density_planner_ros/nodes/reference_planner.py) by
# tools/node_params.py: change the dataclass, then run the tool; test/test_node_parameters.py
# fails when this file and the dataclass differ.
/**/reference_planner:
  ros__parameters:
    # Shipped robot, the older spelling of robot (used where robot is empty) (one of: car,
    #   hovercraft; read-only)
    system: car
    # Robot: a name of config/robots/ or a robot file (docs/robots.md); selects the
    #   kinematics, controller, checkpoint and state/control layout; empty: system (read-
    #   only)
    robot: ''
    # Segments of a plan when a request asks for 0 (1 .. 1000)
    segments: 8
    # Longest plan a request may ask for [segments]; more are refused at once (1 .. 1000)
    max_segments: 100
    # Euler steps per segment (at most the network horizon) (1 .. 50; read-only)
    steps_per_segment: 50
    # NLP goal radius = this x the scenario's goal_tolerance (requests with goal_tolerance
    #   0) (0.01 .. 1)
    goal_tolerance_scale: 0.5
    # NLP goal radius [m] before any scenario is known (0.001 .. 100)
    goal_tolerance: 0.15
    # Safety margin added to every obstacle radius in the NLP [m]; the density check decides
    #   whether the plan is safe (the replanner's re-plans add its replan_inflate) (0 .. 10)
    inflate: 0.1
    # Weight of sum ||u_j||^2 in the NLP objective (0 .. 1e+06; read-only)
    effort_weight: 0.001
    # ipopt iteration limit (1 .. 100000; read-only)
    max_iter: 300
    # ipopt CPU time limit per solve [s] (0.01 .. 3600; read-only)
    max_cpu_time: 10.0
    # Plan and publish /reference_trajectory when a new /scenario arrives
    plan_on_scenario: true
    # Plan from the latest estimate and publish this often [s]; 0 = off (0 .. 3600; read-
    #   only)
    replan_period: 0.0
    # Also publish every /plan_reference result on /reference_trajectory
    publish_service_plans: false
    # With plan_on_scenario: wait at most this long after a new /scenario for the
    #   simulator's hold (its estimate and estimate_id) before planning from the latest
    #   state estimate [s] (0 .. 60)
    hold_wait: 1.0
    # Frame of the published plans; the scenario, the estimates and the events must be in it
    #   (an empty frame_id counts as this one)
    frame_id: map
    # A state estimate, plan or report stamped more than this before now is stale and
    #   refused; an unstamped one (stamp 0) counts from its arrival [s] (0.001 .. 1e+06)
    max_age: 5.0
    # Allowance for clock skew: stamps up to this far after now are accepted, later ones
    #   refused [s] (0 .. 3600)
    future_tolerance: 0.5
    # Publish /diagnostics this often [s]; 0 = never (0 .. 3600; read-only)
    diagnostics_period: 1.0
