# density_planner_ros risk_estimator: learned density -> collision risk per segment.
/**/risk_estimator:
  ros__parameters:
    system: car
    checkpoint: ""               # "" = the shipped checkpoint of the flow (models/<system>_trajectory.pt)
    flow: network                # network (all-steps checkpoint) | paper-network | exact
    estimator: ""                # "" = core default (importance) | barycentric (the paper's) | nearest | monte_carlo
    samples: 1000
    hull_samples: 20000          # barycentric / nearest only
    seed: 0
    threshold: 0.0001            # gamma
    report_on_topic: true        # check /reference_trajectory -> /risk_report, /risk_markers
    marker_samples: 150          # 0 = no reachable-set markers
    marker_stride: 5             # 150 x every 5th step: the points of 300 x every 10th, half the push
    markers_on_service: false
    max_segments: 200
    frame_id: map
    diagnostics_period: 1.0      # s between /diagnostics messages (0 = never)
    confidence: 0.95             # one-sided upper bounds that safety is decided on
    model_margin: auto           # obstacle inflation for the flow's error: auto (calibrated) or metres, e.g. '0.005'
    resimulate: true             # point estimates of the samples inside an inflated obstacle from the true closed loop
    max_pairs: 2000              # segments x obstacles per check; larger requests are refused
    start_tolerance: 0.5         # m: a plan must start this close to the state it is judged from
    start_heading_tolerance: 0.5 # rad
    service_queue_depth: 200     # /estimate_risk requests that may wait
    max_age: 5.0                 # s: older state estimates, plans and reports are refused
    future_tolerance: 0.5        # s: stamps this far in the future are accepted (clock skew)
