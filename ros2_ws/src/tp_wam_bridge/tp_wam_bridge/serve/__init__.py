"""ROS-free cores of the live nodes: parameters, publishing schedules, clocks, runners.

The rclpy adapters in `tp_wam_bridge.nodes` only declare, subscribe, publish and convert; every
decision they need is made here, where tests run without ROS.
"""
