"""Replaying recorded demos against the simulated WAM, and comparing what the arms did (ROS-free)."""
