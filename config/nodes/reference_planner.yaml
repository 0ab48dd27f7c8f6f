# density_planner_ros reference_planner: the Appendix C NLP behind /plan_reference.
/**/reference_planner:
  ros__parameters:
    system: car
    segments: 8                  # default plan length (requests with segments = 0)
    steps_per_segment: 50
    goal_tolerance_scale: 0.5    # NLP goal radius = 0.5 x the scenario's goal_tolerance
    goal_tolerance: 0.15         # m, NLP goal radius before any scenario is known
    inflate: 0.1                 # m added to every obstacle radius in the NLP (the density check decides the rest)
    effort_weight: 0.001
    max_iter: 300
    max_cpu_time: 10.0           # s per solve
    plan_on_scenario: true       # publish /reference_trajectory for each new /scenario
    hold_wait: 1.0               # s: wait this long for the simulator's hold to plan from
    replan_period: 0.0           # s; 0 = no periodic re-planning
    publish_service_plans: false # also publish /plan_reference results
    frame_id: map
    max_segments: 100            # longest plan a /plan_reference request may ask for
    diagnostics_period: 1.0      # s between /diagnostics messages (0 = never)
    max_age: 5.0                 # s: older state estimates, plans and reports are refused
    future_tolerance: 0.5        # s: stamps this far in the future are accepted (clock skew)
