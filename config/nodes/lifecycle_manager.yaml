# density_planner_ros lifecycle_manager: brings managed nodes up through their lifecycle, as
# Nav2's does.
# Generated from LifecycleManagerParameters (density_planner_ros/nodes/lifecycle_manager.py) by
# tools/node_params.py: change the dataclass, then run the tool; test/test_node_parameters.py
# fails when this file and the dataclass differ.
/**/lifecycle_manager:
  ros__parameters:
    # Managed nodes, brought up in this order (names relative to the manager's namespace)
    #   (read-only)
    node_names: [risk_estimator]
    # Configure and activate the managed nodes at start-up (read-only)
    autostart: true
    # Longest wait for a node's lifecycle services and for one transition (configure loads
    #   the model) [s] (0.1 .. 3600; read-only)
    transition_timeout: 120.0
    # Ask every managed node's state this often after the bring-up, to bring a restarted one
    #   up again [s]; 0 = never (0 .. 3600; read-only)
    check_period: 1.0
    # Publish /diagnostics this often [s]; 0 = never (0 .. 3600; read-only)
    diagnostics_period: 1.0
