"""The demos: the closed loop of all nodes (bring-up, watch, summary, picture) and the
office demo on an occupancy grid."""
