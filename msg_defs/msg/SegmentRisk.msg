# Collision risk of one control segment of a reference trajectory.
#
# "risk" is the paper's Eq. 3 summed over this segment: the sum over its steps and the
# obstacles of P_t(O_i), i.e. the expected number of (step, obstacle) pairs spent inside
# an obstacle. It is not a probability and can exceed 1. "collision_probability" is the
# probability of touching an obstacle at some step of the segment (at most the risk).

# Index of the segment in ReferenceTrajectory.controls (0-based).
uint32 index
# Eq. 3 risk of the segment (estimate), >= 0.
float64 risk
# Standard error of risk.
float64 std_error
# One-sided upper confidence bound of this segment's own risk (RiskReport.confidence).
float64 risk_upper
# Upper bound of the risk of segments 0..index together (what "safe" is decided on).
float64 prefix_upper
# Probability of touching an obstacle during this segment; NaN when the estimator follows
# no trajectories (interpolation estimators: only the upper bound is given).
float64 collision_probability
# Upper confidence bound of collision_probability, in [0, 1].
float64 collision_probability_upper
# Sum over obstacles of P_t(O_i) at each integration step of the segment (length steps_per_segment).
float64[] per_step
# True when prefix_upper <= the report's threshold: segments 0..index are certified.
bool safe
# Wall-clock time spent estimating this segment [s].
float64 compute_time
