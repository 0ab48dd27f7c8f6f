# Result of a collision-risk estimation of a reference trajectory.
#
# total_risk is the paper's Eq. 3 (sum over steps and obstacles of P_t(O_i)): the expected
# number of (step, obstacle) pairs spent inside an obstacle, >= 0, not bounded by 1.
# collision_probability is the probability of touching an obstacle at some step, in [0, 1].
# "safe" is decided on total_risk_upper, never on the point estimate.

# Stamp = time the estimate finished; frame of the evaluated trajectory.
std_msgs/Header header
# plan_id of the ReferenceTrajectory that was evaluated.
uint64 plan_id
# False when no estimate could be made (see reason); the other fields are then meaningless.
bool valid
# Why the report is invalid, or an informational note; empty when nothing to say.
string reason
# Segment where an invalid estimate broke down (-1: not segment specific or valid).
int32 invalid_segment
# Kind of the breakdown (input, domain_start, domain, non_finite, degenerate, no_margin,
# numerical); empty when valid.
string invalid_kind
# True when valid and total_risk_upper <= threshold.
bool safe
# Risk threshold gamma the plan's upper bound must not exceed to be safe.
float64 threshold
# Eq. 3 risk of the whole trajectory (estimate), >= 0.
float64 total_risk
# Standard error of total_risk.
float64 std_error
# One-sided upper confidence bound of total_risk at "confidence" (plus excluded_mass).
float64 total_risk_upper
# Probability of touching an obstacle at some step of the trajectory; NaN when the estimator
# follows no trajectories.
float64 collision_probability
# Upper confidence bound of collision_probability, in [0, 1].
float64 collision_probability_upper
# Confidence level of the upper bounds, in (0, 1).
float64 confidence
# Largest obstacle inflation applied for the flow model's calibrated position error [m].
float64 model_margin
# Gaussian mass outside the truncated initial support (added to every upper bound).
float64 excluded_mass
# Estimated mass of initial states the flow model could not follow (their errors left its
# domain); bounded and added to the upper bounds.
float64 unknown_mass
# How the upper bounds were obtained (one line).
string bound
# Name of the estimator and flow model that produced the report (e.g. "importance/network").
string estimator
# Number of samples the estimator was configured with (0 if not sample-based).
uint32 samples
# Number of samples it actually drew (adaptive estimators draw more where needed).
uint32 samples_used
# Total wall-clock time of the estimation [s].
float64 compute_time
# Per-segment results, in segment order.
SegmentRisk[] segments
