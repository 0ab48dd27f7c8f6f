# Random environments and settings of `density-planner evaluate` (paper Sec. 5.2, Fig. 8).
#
# An environment is drawn from numpy's default_rng([seed, attempt]) per system:
#   1. the goal position uniformly in the `goal` box;
#   2. the obstacle count uniformly in `obstacles.count` (inclusive);
#   3. per obstacle: radius uniform in `obstacles.radius`; centre at a fraction
#      `along` (uniform) of the straight start->goal segment, shifted by `lateral`
#      (uniform, metres) perpendicular to it in the xy-plane (and, for the
#      hovercraft, by `vertical` in z); an obstacle whose surface comes within
#      `min_start_gap` of the start position or `min_goal_gap` of the goal position
#      is redrawn (up to 100 times, then the environment is discarded);
#   4. `near_start.count` (uniform, inclusive) further obstacles beside the route near
#      the start, where the initial uncertainty is still large (it contracts from
#      the 5-sigma support, 0.5 m, to about 0.1 m in 1.5 s): centre `along` metres along the route,
#      on a random side, at the route's height, its surface `gap` metres from the
#      straight route line. The distance-based baselines meet them with too little
#      clearance, the reachability baseline with too much.
# The environment is kept only if the `original` NLP plan is feasible (converged,
# goal region reached, no slack: collision-free with respect to the real obstacles),
# as in the paper; attempts continue until `envs` environments are kept or
# `max_attempts` draws are used. The same environments serve every method.
car:
  start: [0.0, 0.0, 0.0]            # x, y, theta (facing the goal region)
  goal: {x: [8.0, 10.0], y: [-1.0, 1.0]}
  segments: 10                      # N segments of L steps (dt 0.02 s): a 10 s plan
  steps_per_segment: 50
  goal_tolerance: 0.3               # m, goal region radius
  obstacles:
    count: [3, 6]
    radius: [0.2, 0.6]              # m
    along: [0.2, 0.9]               # fraction of the start->goal segment
    lateral: [-0.8, 0.8]            # m, centre offset perpendicular to the route
    min_start_gap: 0.4              # m, surface to start position
    min_goal_gap: 0.6               # m, surface to goal position
  near_start:                       # 3..8 obstacles in all
    count: [0, 2]
    along: [0.7, 1.4]               # m: passed after ~0.8-1.6 s
    gap: [0.1, 0.3]                 # m: passable, but not with a fixed 0.1 m margin
hovercraft:
  start: [0.0, 0.0, 0.0, 0.0]       # x, y, z, theta
  goal: {x: [8.0, 10.0], y: [-1.0, 1.0], z: [0.5, 1.5]}
  segments: 10
  steps_per_segment: 50
  goal_tolerance: 0.3
  obstacles:
    count: [3, 6]
    radius: [0.2, 0.6]
    along: [0.2, 0.9]
    lateral: [-0.8, 0.8]
    vertical: [-0.5, 0.5]           # m, centre offset in z from the straight route
    min_start_gap: 0.4
    min_goal_gap: 0.6
  near_start:
    count: [0, 2]
    along: [0.7, 1.4]
    gap: [0.1, 0.3]
# Environment families: changes applied to every system section above (which, as written,
# are the `passages` family). `evaluate --family NAME` draws from one; the report says which.
#   passages: the default, built so that the worst case matters (docs/evaluation.md): up to
#     two near_start obstacles leave a passage of 0.1-0.3 m beside the route where the
#     initial uncertainty (0.5 m wide at 5 sigma) has not yet contracted: inside the
#     worst-case tube, outside the likely one;
#   paper: the paper's random environments, the discs/spheres along the route only.
families:
  passages: {}
  paper:
    near_start: {count: [0, 0]}
evaluation:
  envs: 20
  max_attempts: 200
  rollouts: 100000                  # true-system Monte Carlo rollouts per feasible plan
  # looks (rollouts) at which a plan's true-system Monte Carlo stops once its Clopper-Pearson
  # interval lies wholly above or below `threshold` (Bonferroni over the looks, `rollouts` the
  # last): a plan colliding in most rollouts is decided after 1000, one without collisions
  # after 50000 (its 98.3 % upper bound, 9.6e-5, is then below 1e-4); [] gives every plan
  # `rollouts`
  truth_looks: [1000, 50000]
  # ... and stops above `threshold` only once it has seen this many collisions (each such
  # plan's rate then known to about 15 %: the mean over plans is dominated by them)
  truth_min_collisions: 50
  # d=<m>: one NLP with the obstacles inflated by m; dr=<m>: Algorithm 1 with a distance
  # test (unsafe when the reference comes within m of a surface) in place of the risk
  methods: [original, d=0.1, d=0.2, d=1.0, dr=0.1, dr=0.2, reach, ours]
  threshold: 1.0e-4                 # gamma of `ours` (`reach` uses 0)
  budget: total                     # prefix risk <= gamma (see replanner.py)
  estimator: default               # risk estimator of `ours` (default: the package default)
  samples: 1000
  flow: network
  # m, obstacles inflated in the NLP re-plans of reach and ours after a repair (first try;
  # then the real obstacles): a remainder planned to touch an obstacle is unsafe again at
  # the next check, and every further repair leaves the NLP less room.
  replan_inflate: 0.1
  # NLP solves per Algorithm 1 run of reach and ours (the depth-first search over repairs
  # needs up to ~60 on the hardest car environments; the core default is 40)
  max_nlp_calls: 100
  # Held-out figures: replan_inflate, max_nlp_calls and the search were chosen on the
  # environments of the tuning seeds; the figures of docs/evaluation.md come from report_seed, whose
  # environments no setting was chosen on. `evaluate` runs report_seed unless --seed is
  # given; a report on a tuning seed says that it is not held out.
  tuning_seeds: [0]
  report_seed: 1
