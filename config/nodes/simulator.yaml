# density_planner_ros simulator: world, true robot, state estimate, events.
/**/simulator:
  ros__parameters:
    system: car                  # car | hovercraft
    world: ""                    # path or shipped name; "" = config/worlds/<system>_default.yaml
    seed: 0                      # true initial error, disturbance and estimate noise
    rate: 1.0                    # simulated seconds per wall second
    publish_rate: 25.0           # Hz of /odom and /state_estimate (simulated time)
    execute_segments: 1          # segments beyond the current one a plan may run before the next must arrive (0 = whole plan)
    require_safe_report: true    # execute only plans certified on /safe_risk_report
    estimate_noise: true         # estimate = true state + a draw of the estimate uncertainty
    estimate_std_scale: 0.5      # estimate error std after start-up / the world's initial std
    hold_event_period: 2.0       # s: repeat the holding event while holding
    start_delay: 0.0             # s: hold at least this long after start-up
    frame_id: map
    child_frame_id: base_link
    threshold: 0.0001            # gamma: the running bound of a report must not exceed it
    diagnostics_period: 1.0      # s between /diagnostics messages (0 = never)
    max_age: 5.0                 # s: older state estimates, plans and reports are refused
    future_tolerance: 0.5        # s: stamps this far in the future are accepted (clock skew)
