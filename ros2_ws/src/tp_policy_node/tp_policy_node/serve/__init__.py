"""The policy on the live cell, without ROS: node parameters, message routing, the 10 Hz tick, throttling.

`tp_policy_node.nodes.policy_node` is the thin rclpy lifecycle adapter over these.
"""
