# One event of the simulator's execution state machine, on /sim_events (reliable,
# transient local, keep last 20). Which fields an event sets is listed at its constant;
# the others keep their defaults (0, -1, NaN-free zeros, empty strings, an all-zero
# Odometry).

# Never published: what a default-constructed message says (a receiver refuses it).
uint8 UNKNOWN=0
# The robot holds (zero velocity) and waits for a verified plan made from `estimate`:
# hold_id, reason, estimate_id, estimate, executed_segments. Re-published every
# hold_event_period with the same hold_id and estimate_id (restamped).
uint8 HOLDING=1
# A plan was accepted at a hold: plan_id, planned_from, segments, plan_segments.
uint8 EXECUTING=2
# A segment begins; plans that continue it are made from `estimate`: plan_id, segment,
# estimate_id, estimate, verified_segments, executed_segments.
uint8 SEGMENT_START=3
# A plan that continues the segment being executed replaced the current one without a
# stop: plan_id, from_plan, planned_from, segment (its index in from_plan), segments,
# plan_segments, lead_time.
uint8 CONTINUED=4
# A segment was completed: plan_id, segment, executed_segments, min_clearance.
uint8 SEGMENT_DONE=5
# The goal region was reached (the run ends): position, distance, executed_segments,
# min_clearance, path_length.
uint8 GOAL_REACHED=6
# The true robot entered an obstacle (the run ends): obstacle, position,
# executed_segments, min_clearance, path_length.
uint8 COLLISION=7
# A plan (or its report) was refused; the robot keeps doing what it did: plan_id, reason.
uint8 PLAN_REJECTED=8

# stamp: when the event was published (the simulator's clock); frame_id: the frame of
# `estimate` and `position` (the simulator's frame_id).
std_msgs/Header header
# One of the constants above.
uint8 event
# The latest hold (1 = the hold at start-up, 2, ...); set in every event.
uint32 hold_id
# The plan the event is about (executing, segment_start, continued, segment_done,
# plan_rejected); 0 otherwise.
uint64 plan_id
# continued: the plan that was replaced.
uint64 from_plan
# executing, continued: the estimate_id the accepted plan was planned from
# (ReferenceTrajectory.planned_from).
uint64 planned_from
# holding, segment_start: the id of `estimate`, unique in the run; a plan made from this
# estimate carries it as ReferenceTrajectory.planned_from. 0 otherwise.
uint64 estimate_id
# holding, segment_start: the state estimate plans are made from, exactly as published
# on /state_estimate at that moment: pose = the state (x, y[, z], yaw), pose and twist
# covariance = its uncertainty (nodes/conversions.py). Stamped like the header.
nav_msgs/Odometry estimate
# segment_start, segment_done: index of the segment in plan_id; continued: the index of
# the continued segment in from_plan; -1 otherwise.
int32 segment
# executing, continued: segments of the plan that may run before the next plan must
# have arrived.
uint32 segments
# executing, continued: segments of the plan.
uint32 plan_segments
# segment_start: segments of the current plan that may run.
uint32 verified_segments
# Segments completed so far in the run.
uint32 executed_segments
# Simulated time of the event [s].
float64 sim_time
# continued: simulated time left in the continued segment when the plan switched [s].
float64 lead_time
# segment_done, goal_reached, collision: the true robot's smallest clearance to the
# obstacles so far [m] (1e9 without obstacles).
float64 min_clearance
# goal_reached, collision: length of the executed path [m].
float64 path_length
# collision: index of the obstacle in /scenario; -1 otherwise.
int32 obstacle
# goal_reached, collision: the true position (z = 0 for the car).
geometry_msgs/Point position
# goal_reached: distance of the true position to the goal [m].
float64 distance
# holding: why the robot holds ("no plan", "end of verified segments", "end of plan",
# "execution error"); plan_rejected: why the plan was refused (one line).
string reason
# The simulator session that published the event: a random nonzero id drawn when it
# starts, the same in every event of the session; set in every event. hold_id counts from
# 1 in each session, so a hold is known by (session, hold_id, estimate_id), never by the
# size of hold_id (a restarted simulator starts at hold 1 again). 0: not stated.
uint64 session
