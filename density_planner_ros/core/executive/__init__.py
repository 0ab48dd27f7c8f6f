"""The ROS-free executives behind the nodes (``nodes/`` adapts each to topics and
services): the simulator session, the receding-horizon replanner, the path monitor, the
grid navigator, the certificates they re-check, and their events."""
