# density_planner_ros replanner: Algorithm 1 over the ROS services (a ROS adapter of
# core.executive.replanner).
# Generated from ReplannerParameters (density_planner_ros/nodes/replanner.py) by
# tools/node_params.py: change the dataclass, then run the tool; test/test_node_parameters.py
# fails when this file and the dataclass differ.
/**/replanner:
  ros__parameters:
    # Shipped robot, the older spelling of robot (used where robot is empty) (one of: car,
    #   hovercraft; read-only)
    system: car
    # Robot: a name of config/robots/ or a robot file (docs/robots.md); selects the
    #   kinematics, controller, checkpoint and state/control layout; empty: system (read-
    #   only)
    robot: ''
    # Timeout of one /estimate_risk call (timeout = unsafe) [s] (0.1 .. 3600)
    risk_timeout: 5.0
    # Timeout of one /plan_reference call (timeout = plan failed). The reference planner may
    #   take 3 ipopt solves of max_cpu_time (10 s) CPU each; a call that timed out keeps the
    #   server busy and the next queues behind it, so this leaves room for a CPU shared 3
    #   ways (a server that leaves the graph ends the wait at once) [s] (0.1 .. 3600)
    plan_timeout: 90.0
    # Frame of the published plans; the scenario, events, references and risk reports must
    #   be in it (an empty frame_id counts as this one)
    frame_id: map
    # A state estimate, plan or report stamped more than this before now is stale and
    #   refused; an unstamped one (stamp 0) counts from its arrival (here: the estimates of
    #   /sim_events) [s] (0.001 .. 1e+06)
    max_age: 5.0
    # Allowance for clock skew: stamps up to this far after now are accepted, later ones
    #   refused [s] (0 .. 3600)
    future_tolerance: 0.5
    # Horizon of the first plan [segments]; later plans use segments - executed segments (at
    #   least what the goal distance needs at 75% of the top speed); 0: from the distance at
    #   nominal_speed (0 .. 1000)
    segments: 8
    # Shortest plan [segments] (1 .. 1000)
    min_segments: 1
    # Longest plan [segments] (1 .. 1000)
    max_segments: 20
    # Speed that sizes the horizon from the distance to the goal when segments = 0 [m/s]
    #   (0.01 .. 100)
    nominal_speed: 0.75
    # Euler steps per segment (1 .. 50; read-only)
    steps_per_segment: 50
    # Plans must end within this x the scenario's goal_tolerance (also sent to the NLP;
    #   Algorithm 1's goal_tolerance) (0.01 .. 1)
    goal_tolerance_scale: 0.5
    # Start Algorithm 1 from a /reference_trajectory planned from the hold's estimate (its
    #   planned_from)
    use_reference: true
    # At the first hold, wait this long for such a reference before planning one [s] (0 ..
    #   60)
    reference_wait: 2.0
    # Runs per hold (each with one segment more) before pausing (1 .. 100)
    max_attempts: 3
    # After a hold's runs found no verified plan (e.g. a service was down), try that hold
    #   again after this long [s] (0.1 .. 3600)
    retry_after: 3.0
    # At each segment start, prepare the next plan from the new estimate while the segment
    #   runs (false: plan only at holds)
    continue_on_move: true
    # Time budget of one on-the-move run on the executive's clock (the node's: simulated
    #   with use_sim_time); keep it below the segment duration [s] (0.05 .. 3600)
    continuation_time: 0.6
    # Re-publish the last verified plan if the robot still holds for it after this long [s]
    #   (0.1 .. 3600)
    resend_after: 5.0
    # Risk threshold gamma a verified plan must meet (on the upper bounds) (0 .. 1)
    threshold: 0.0001
    # total: the prefix 0..j must have risk <= gamma; per_segment: each segment (paper's
    #   literal rule) (one of: total, per_segment)
    budget: total
    # Perturbation range per control as a fraction of its span (control_high - control_low),
    #   in (0, 1] (1e-06 .. 1)
    search_range_fraction: 0.4
    # Perturbation grid steps per side and control (1 .. 50)
    search_steps: 4
    # Absolute perturbation range per control (v[, v_z], w); empty = range_fraction of each
    #   span
    # search_ranges: []    (unset)
    # Candidate order: rays (probe and bisect the grid's rays), nearest (every grid point by
    #   distance) or random (max_candidates seeded uniform draws in the range, by distance)
    #   (one of: rays, nearest, random)
    search_order: rays
    # Seed of the candidates of order random (0 .. 2.14748e+09)
    search_seed: 0
    # Candidates risk-checked per unsafe segment and window (1 .. 100000)
    search_max_candidates: 64
    # Most consecutive segments perturbed together (1 .. 10)
    search_max_window: 2
    # Skip candidates whose reference enters an obstacle without a risk check
    search_prescreen: true
    # Last resort: perturb the unsafe segment's predecessor and re-plan the unsafe segment
    #   with the NLP
    search_backtrack: true
    # Safe candidates in a row from which the NLP cannot reach the goal before a window is
    #   given up (1 .. 1000)
    search_max_nlp_failures: 3
    # NLP solves per run, the initial one included (1 .. 100000)
    max_nlp_calls: 20
    # Risk checks per run (1 .. 1e+06)
    max_risk_calls: 400
    # Wall-time budget of one run [s] (0.1 .. 86400)
    max_time: 120.0
    # Obstacles are inflated by this much in the NLP re-plans of the remainder after a
    #   repair (then one cold retry with the real obstacles); 0 = the paper's re-plan [m] (0
    #   .. 10)
    replan_inflate: 0.3
    # Each retry of a hold whose runs found no safe plan goes one stage further: configured,
    #   widened, sampled 1, 2, ... (false: every retry repeats the configured runs)
    escalation_enabled: true
    # Perturbation range of the escalated runs (widened, sampled) per control as a fraction
    #   of its span; 1: the whole control range from any control (1e-06 .. 1)
    escalation_range_fraction: 1.0
    # Grid steps per side and control of the widened run (order nearest) (1 .. 50)
    escalation_steps: 6
    # Candidates risk-checked per unsafe segment and window in an escalated run (widened:
    #   the nearest grid points; sampled: seeded uniform draws) (1 .. 100000)
    escalation_candidates: 48
    # The escalated runs start from a fresh NLP plan with the obstacles inflated by this
    #   much more (at most a quarter of the estimate's clearance; if that fails, the real
    #   obstacles) [m] (0 .. 10)
    escalation_inflate: 0.3
    # Publish /diagnostics this often [s]; 0 = never (0 .. 3600; read-only)
    diagnostics_period: 1.0
