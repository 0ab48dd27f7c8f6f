# Collision risk of one control segment of a reference trajectory.

# Index of the segment in ReferenceTrajectory.controls (0-based).
uint32 index
# Collision probability of the segment, in [0, 1].
float64 risk
# Collision probability at each integration step of the segment (length steps_per_segment).
float64[] per_step
# True when risk <= the report's threshold.
bool safe
# Wall-clock time spent estimating this segment [s].
float64 compute_time
