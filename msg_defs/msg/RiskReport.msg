# Result of a collision-risk estimation of a reference trajectory.

# Stamp = time the estimate finished; frame of the evaluated trajectory.
std_msgs/Header header
# plan_id of the ReferenceTrajectory that was evaluated.
uint64 plan_id
# False when no estimate could be made (see reason); the other fields are then meaningless.
bool valid
# Why the report is invalid, or an informational note; empty when nothing to say.
string reason
# True when every segment is safe (risk <= threshold).
bool safe
# Risk threshold a segment must not exceed to be safe, in [0, 1].
float64 threshold
# Collision probability of the whole trajectory, in [0, 1].
float64 total_risk
# Name of the estimator that produced the report (e.g. "density", "monte_carlo").
string estimator
# Number of samples the estimator used (0 if not sample-based).
uint32 samples
# Total wall-clock time of the estimation [s].
float64 compute_time
# Per-segment results, in segment order.
SegmentRisk[] segments
