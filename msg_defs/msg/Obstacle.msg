# A circular (2-D) or spherical (3-D) obstacle.

# Centre of the obstacle in the scenario frame [m]; z is ignored by 2-D systems.
geometry_msgs/Point center
# Radius of the obstacle [m], > 0.
float64 radius
