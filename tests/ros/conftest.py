"""Tests in this folder run the real rclpy nodes: they need a sourced ROS 2 Jazzy and the built workspace.

    source /opt/ros/jazzy/setup.bash && source ros2_ws/install/setup.bash && pytest tests/ros -ra

Each test module starts with `pytest.importorskip("rclpy", reason=...)`, so without ROS every module is
reported as skipped with that reason (also when this folder is run on its own). The fixtures give every
test its own rclpy context and a DDS domain of its own on localhost, spun by a MultiThreadedExecutor on a
background thread, like the nodes' own `main()`.
"""

from __future__ import annotations

import os
import threading
import time

import pytest

ROS_REASON = "rclpy is not installed: these tests need a sourced ROS 2 Jazzy (source /opt/ros/jazzy/setup.bash)"


@pytest.fixture(scope="session", autouse=True)
def _isolated_dds():
    """Keep the tests' DDS traffic on this machine and off the lab's domain."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    yield


@pytest.fixture()
def ros_context():
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


class Spinner:
    """A MultiThreadedExecutor spinning on a thread; nodes are added and removed while it runs."""

    def __init__(self, context):
        from rclpy.executors import MultiThreadedExecutor

        self.context = context
        self.executor = MultiThreadedExecutor(num_threads=4, context=context)
        self.nodes = []
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def close(self):
        self.executor.shutdown(timeout_sec=5.0)
        for node in reversed(self.nodes):
            node.destroy_node()
        self.thread.join(5.0)


@pytest.fixture()
def spinner(ros_context):
    s = Spinner(ros_context)
    yield s
    s.close()


def wait_for(predicate, timeout_s: float = 10.0, period_s: float = 0.02) -> bool:
    """Poll `predicate` until it is true or `timeout_s` passes; returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return bool(predicate())


@pytest.fixture()
def waiter():
    return wait_for
