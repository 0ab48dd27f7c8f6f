# density_planner_ros lifecycle_manager: brings the managed nodes up (configure, activate).
/**/lifecycle_manager:
  ros__parameters:
    node_names: [risk_estimator]   # managed nodes, in bring-up order (relative names)
    autostart: true                # configure and activate them at start-up
    transition_timeout: 120.0      # longest wait for a node's services / one transition [s]
    check_period: 1.0              # re-bring-up a restarted node; 0 = never [s]
    diagnostics_period: 1.0
