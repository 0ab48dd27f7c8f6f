# A planned reference trajectory: piecewise-constant controls over segments,
# each segment integrated with steps_per_segment steps of length dt.

# Stamp = time the plan was made; frame of the position states.
std_msgs/Header header
# Unique id of this plan (echoed back in RiskReport.plan_id).
uint64 plan_id
# The SimEvent.estimate_id of the estimate (a hold's or a segment start's) this plan was
# planned from; the simulator accepts a plan only for its current hold or segment start.
# 0 = not planned from a simulator estimate.
uint64 planned_from
# Name of the dynamical system (e.g. "car"); defines state and control layout.
string system
# Integration time step [s].
float64 dt
# Number of integration steps per control segment.
uint32 steps_per_segment
# Length of one state vector.
uint32 state_dim
# Length of one control vector.
uint32 control_dim
# States, row-major, shape (segments * steps_per_segment + 1) x state_dim.
float64[] states
# Controls, row-major, shape segments x control_dim (one row per segment).
float64[] controls
