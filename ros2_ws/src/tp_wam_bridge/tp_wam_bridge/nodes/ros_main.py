"""The `main()` every node shares: init, build the node, spin an executor, shut down cleanly.

A configuration problem (bad parameter, unreadable spec or checkpoint) ends the process with exit code 2
and one clear line instead of a traceback, like any ROS tool given bad arguments. `kill -USR1 <pid>` prints
every thread's Python stack to stderr (faulthandler): a node that does not stop shows where it waits.
"""

from __future__ import annotations

import contextlib
import faulthandler
import signal
import sys
import time
from collections.abc import Callable

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

from tp_wam_bridge.config_io import ConfigError

EXIT_CONFIG = 2


def run_node(make_node: Callable[[], object], args=None, threads: int = 1, name: str = "node") -> int:
    """Create the node with `make_node()` and spin it; `threads` > 1 uses a MultiThreadedExecutor."""
    with contextlib.suppress(ValueError, RuntimeError, AttributeError):  # not the main thread, or no SIGUSR1
        faulthandler.register(signal.SIGUSR1, all_threads=True, chain=False)
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = make_node()
        except (ConfigError, ParameterException, ValueError, FileNotFoundError) as exc:
            print(f"[{name}] configuration error: {exc}", file=sys.stderr)
            return EXIT_CONFIG
        executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else SingleThreadedExecutor()
        executor.add_node(node)
        try:
            executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except RuntimeError:
            # Ctrl-C shut the context down under a spinning executor: the wait set ("failed to initialize
            # wait set: the given context is not valid", an RCLError) or a take from a subscription torn
            # down mid-call (pybind11's "Unable to convert call argument to Python object") fails. That is
            # the shutdown, not an error; the same failure with the context still up is raised. rclpy shuts
            # the context down from its own signal thread, so the check allows it a moment to get there.
            if not _context_goes_down(node.context, within_s=1.0):
                raise
        finally:
            _ignore_interrupts()
            executor.shutdown()
        return 0
    finally:
        _ignore_interrupts()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _context_goes_down(context, within_s: float) -> bool:
    deadline = time.monotonic() + within_s
    while context.ok():
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def _ignore_interrupts() -> None:
    """Teardown runs to its end: Ctrl-C in a terminal reaches every process of the group, and `ros2 launch`
    forwards its own SIGINT to its children too, so a node sees a second one while it stops its threads."""
    with contextlib.suppress(ValueError):  # not the main thread (embedded use): nothing to change
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def publish_while_up(node, publisher, msg) -> bool:
    """Publish from a node's own thread (capture, simulation, publisher queue); False once ROS is shutting down.

    Ctrl-C shuts the context down from the signal handler before destroy_node() stops the node's threads;
    a publish in between raises RCLError ("publisher's context is invalid"). That frame is dropped silently
    (the process is ending); an error while the context is still up is raised as before.
    """
    if not node.context.ok():
        return False
    try:
        publisher.publish(msg)
    except RCLError:
        if node.context.ok():
            raise
        return False
    return True


def exit_with(code: int) -> None:
    if code:
        sys.exit(code)
