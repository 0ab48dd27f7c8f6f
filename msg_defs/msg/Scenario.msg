# A planning problem: where to go, from where, and what to avoid.

# Stamp and frame in which start, goal and obstacles are expressed.
std_msgs/Header header
# Name of the dynamical system the planner uses (e.g. "car"); selects state layout.
string system
# Start state, length = the system's state dimension.
float64[] start
# Goal state (or its position part), length <= the system's state dimension.
float64[] goal
# Distance to the goal [m] below which it counts as reached.
float64 goal_tolerance
# Obstacles to avoid.
Obstacle[] obstacles
