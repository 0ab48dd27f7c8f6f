# density_planner_ros risk_estimator: learned density -> collision risk per segment.
risk_estimator:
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
    marker_samples: 300          # 0 = no reachable-set markers
    marker_stride: 10
    markers_on_service: false
    max_segments: 200
    frame_id: map
    diagnostics_period: 1.0      # s between /diagnostics messages (0 = never)
