"""Real cameras through OpenCV: sources, capture with reconnect, rate control, CameraInfo (ROS-free)."""
