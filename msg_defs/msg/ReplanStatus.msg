# The outcome of one Algorithm 1 run of the replanner, on /replanner/status (reliable,
# transient local, keep last 20): at a hold (hold_id > 0) or on the move, continuing a
# segment of a published plan (continues > 0).

# Never published: what a default-constructed message says.
uint8 UNKNOWN=0
# The run found a verified plan; it was published as plan_id on /safe_trajectory.
uint8 PLAN=1
# The run found no verified plan (reason); nothing was published.
uint8 INFEASIBLE=2
# The run could not be made (reason): a malformed input, a service that is down, an
# internal error.
uint8 ERROR=3

# stamp: when the run ended; frame_id: the replanner's frame.
std_msgs/Header header
# One of the constants above.
uint8 event
# PLAN: the id of the published plan; 0 otherwise.
uint64 plan_id
# At a hold: its hold_id (SimEvent.hold_id); 0 on the move.
uint32 hold_id
# At a hold: 1, 2, ... (the first max_attempts plan one segment more each; later
# retries, the escalation stages, go on counting and name their stage in reason);
# 0 on the move.
uint32 attempt
# On the move: the plan whose segment is continued; 0 at a hold.
uint64 continues
# On the move: the index of that segment; -1 at a hold.
int32 segment
# The SimEvent.estimate_id of the estimate the run planned from.
uint64 planned_from
# The run started from a /reference_trajectory (initial_plan_id) planned from that
# estimate.
bool used_reference
# That reference's plan_id; 0 when the run made its own first NLP plan or continued a plan.
uint64 initial_plan_id
# Segments planned.
uint32 segments
# True: a plan whose every segment is verified (PLAN).
bool feasible
# Algorithm 1's summary, or why the run failed (one line).
string reason

# The plan Algorithm 1 started from, as its first risk check saw it (before any repair):
# states row-major ((segments * steps_per_segment + 1) x state_dim; empty when the run
# never got that far), the Eq. 3 estimate and upper bound of the whole plan, the upper
# bound of every running total (prefix 0..j), and the first segment whose running bound
# exceeded the threshold (-1: the initial plan was already safe).
float64[] initial_states
float64 initial_total_risk
float64 initial_total_risk_upper
float64[] initial_prefix_upper
int32 first_unsafe_segment

# The verified plan (the verified prefix when infeasible): Eq. 3 estimate and its
# upper bound, the per-segment estimates, the segments whose controls were perturbed.
float64 total_risk
float64 total_risk_upper
float64[] segment_risks
uint32[] perturbed
# Work of the run: NLP solves, risk checks, wall time [s].
uint32 nlp_calls
uint32 risk_calls
float64 run_time
# INFEASIBLE: the lowest decision risk any candidate reached (-1: none).
float64 best_candidate_risk
# On the move: the estimate's tracking error to the continued segment's start (the mean
# of the initial error of the run's checks); empty at a hold.
float64[] mean_error
# The threshold the plan was verified against.
float64 threshold
