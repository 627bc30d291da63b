"""run_node's rule for an error under a spinning executor: the shutdown's own failures end the process with 0
and no traceback; the same failure while ROS is still up is raised. Each case runs a real rclpy node in its
own process (rclpy.init is process-wide)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("rclpy", reason="rclpy is not installed: these tests need a sourced ROS 2 Jazzy")

SCRIPT = textwrap.dedent("""
    import sys
    from rclpy.node import Node
    from tp_wam_bridge.nodes.ros_main import run_node

    SHUT_DOWN_FIRST = sys.argv[1] == "shutdown"

    class Failing(Node):
        def __init__(self):
            super().__init__("failing")
            self.create_timer(0.05, self.tick)

        def tick(self):
            if SHUT_DOWN_FIRST:
                self.context.shutdown()  # what rclpy's SIGINT handler does before a take fails
            raise RuntimeError("Unable to convert call argument to Python object")

    sys.exit(run_node(Failing, name="failing"))
""")


def _run(mode: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", SCRIPT, mode], capture_output=True, text=True, timeout=60)


def test_a_runtime_error_after_the_context_went_down_is_the_shutdown():
    done = _run("shutdown")
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Traceback" not in done.stderr, done.stderr[-3000:]


def test_a_runtime_error_while_ros_is_up_is_raised():
    done = _run("up")
    assert done.returncode != 0
    assert "RuntimeError: Unable to convert call argument" in done.stderr, done.stderr[-3000:]
