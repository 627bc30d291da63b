"""Tests in this folder run the real rclpy nodes; they need a sourced ROS 2 Jazzy environment."""

import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy is not installed: these tests need a sourced ROS 2 Jazzy")
