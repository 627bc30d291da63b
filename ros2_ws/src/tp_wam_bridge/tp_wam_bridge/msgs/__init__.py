"""tp_msgs registration into rosbags and message <-> array conversions (no rclpy)."""
