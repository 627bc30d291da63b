"""Barrett WAM cell I/O and control (ROS-free cores; rclpy adapters live in tp_wam_bridge.nodes)."""
