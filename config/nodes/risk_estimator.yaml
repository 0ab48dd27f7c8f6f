# density_planner_ros risk_estimator: learned density -> collision risk per segment.
risk_estimator:
  ros__parameters:
    system: car
    checkpoint: ""               # "" = shipped models/<system>.pt
    flow: network                # network | exact
    estimator: barycentric       # barycentric | nearest | monte_carlo (| any registered one)
    samples: 1000
    hull_samples: 20000
    seed: 0
    threshold: 0.0001            # gamma
    report_on_topic: true        # check /reference_trajectory -> /risk_report, /risk_markers
    marker_samples: 300          # 0 = no reachable-set markers
    marker_stride: 10
    markers_on_service: false
    max_segments: 200
    frame_id: map
