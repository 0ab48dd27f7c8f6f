"""The ROS graph's contract, without rclpy: every topic and service with its QoS, the
node list, and how a node process is started (command line, namespace, domain)."""
