"""Temporal Policy learning library (ROS-free; the rclpy adapter lives in tp_policy_node.nodes)."""
