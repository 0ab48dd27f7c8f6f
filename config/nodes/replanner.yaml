# density_planner_ros replanner: Algorithm 1 through /estimate_risk and /plan_reference.
# Every parameter is a field of core/executive/replanner.py RecedingHorizonSettings, its
# Algorithm 1 settings (core/planning/replan_settings.py ReplannerSettings, PerturbationSearch
# as search_*) or nodes/replanner.py ReplannerNodeSettings; the defaults are theirs.
/**/replanner:
  ros__parameters:
    system: car
    # receding horizon
    segments: 8                  # first plan; then segments - executed (receding horizon)
    min_segments: 1
    max_segments: 20
    nominal_speed: 0.75          # m/s, sizes the horizon from the goal distance when segments = 0
    steps_per_segment: 50
    goal_tolerance_scale: 0.5    # plans end within 0.5 x the scenario's goal_tolerance
    use_reference: true          # start from the /reference_trajectory planned from the hold's estimate
    reference_wait: 2.0          # s, at the first hold only
    max_attempts: 3              # runs per hold before pausing
    retry_after: 3.0             # s, then the hold is tried again
    continue_on_move: true       # prepare the next plan at each segment start, while moving
    continuation_time: 0.6       # s, budget of one on-the-move run (< segment duration)
    resend_after: 5.0            # s
    # Algorithm 1
    threshold: 0.0001            # gamma
    budget: total                # total | per_segment
    max_nlp_calls: 20
    max_risk_calls: 400
    max_time: 120.0              # s per run
    replan_inflate: 0.3          # m added to the obstacles in the re-plans after a repair (0.4 m with the NLP's 0.1)
    # perturbation search (core PerturbationSearch)
    search_range_fraction: 0.4   # range per control / its span
    search_steps: 4              # grid steps per side
    # search_ranges: [0.8, 0.8]  # absolute ranges per control instead (v, w)
    search_order: rays           # rays | nearest
    search_max_candidates: 64    # risk checks per unsafe segment and window
    search_max_window: 2         # consecutive segments perturbed together
    search_prescreen: true
    search_backtrack: true
    search_max_nlp_failures: 3
    # services and inputs
    risk_timeout: 5.0            # s per /estimate_risk call (timeout = unsafe)
    plan_timeout: 15.0           # s per /plan_reference call (timeout = failed)
    frame_id: map
    diagnostics_period: 1.0      # s between /diagnostics messages (0 = never)
    max_age: 5.0                 # s: older estimates are refused
    future_tolerance: 0.5        # s: stamps this far in the future are accepted (clock skew)
