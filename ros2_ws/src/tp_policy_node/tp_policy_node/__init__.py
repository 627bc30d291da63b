"""Temporal Policy learning library (ROS-free; the rclpy adapter lives in tp_policy_node.nodes)."""

__version__ = "0.1.0"
