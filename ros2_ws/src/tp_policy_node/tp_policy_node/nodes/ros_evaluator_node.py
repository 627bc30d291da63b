"""The ROS evaluation's listener: one rclpy node per episode that hears the cell and asks for POLICY.

    python tools/ros_evaluate.py --ckpt runs/demo/train/temporal --episodes 20 --out runs/eval_ros/tp

It subscribes to the task verdict (/sim/task_status), the bridge's /tp/arbitration, the chunks and the policy's
status, converts each message and hands it to the episode record (evaluation/over_ros.py, where every decision
lives), and calls /tp/set_mode. Topics come from the cell spec.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import rclpy
from rclpy.executors import SingleThreadedExecutor
from tp_msgs.msg import ActionChunk, ArbitrationState, PolicyStatus, TaskStatus
from tp_msgs.srv import SetMode

from tp_policy_node.evaluation.over_ros import RosEpisode
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import (
    SetModeRequest,
    msg_to_arbitration,
    msg_to_chunk,
    msg_to_policy_status,
    msg_to_task_status,
    set_mode_request_to_msg,
)
from tp_wam_bridge.nodes.ros_factory import RclpyFactory
from tp_wam_bridge.nodes.ros_qos import reliable, transient_local


@contextmanager
def ros_context() -> Iterator[object]:
    """An rclpy context of the evaluation's own (its listeners' nodes live in it), shut down on exit."""
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


class EpisodeListener:
    """An rclpy node (in `context`) spun on its own thread, feeding `episode` until `close()`."""

    def __init__(self, context, spec: CellSpec, episode: RosEpisode):
        self.episode = episode
        self.lock = threading.Lock()
        self.node = rclpy.create_node(f"ros_evaluator_{episode.index}", context=context)
        t = spec.topics
        n = self.node
        n.create_subscription(TaskStatus, t.task_status, self._guard(lambda m: episode.on_task(msg_to_task_status(m))),
                              reliable(10))
        n.create_subscription(ArbitrationState, t.arbitration,
                              self._guard(lambda m: episode.on_arbitration(msg_to_arbitration(m))), transient_local())
        n.create_subscription(ActionChunk, t.action_chunk, self._guard(lambda m: episode.on_chunk(msg_to_chunk(m))),
                              reliable(10))
        n.create_subscription(PolicyStatus, t.policy_status,
                              self._guard(lambda m: episode.on_policy_status(msg_to_policy_status(m))), reliable(10))
        self.set_mode = n.create_client(SetMode, t.set_mode)
        self.spinner = SingleThreadedExecutor(context=context)
        self.spinner.add_node(n)
        self.thread = threading.Thread(target=self._spin, daemon=True, name="ros-evaluator")
        self.thread.start()

    def _guard(self, handler):
        def callback(msg):
            with self.lock:
                handler(msg)
        return callback

    def _spin(self) -> None:
        try:
            self.spinner.spin()
        except Exception:  # noqa: BLE001 - the context shuts down under it at the end
            pass

    def ready(self) -> bool:
        """The bridge publishes, the policy ticks and the mode service answers."""
        with self.lock:
            up = self.episode.arbitration is not None and self.episode.policy_alive
        return up and self.set_mode.service_is_ready()

    def request_policy(self, reason: str, timeout_s: float = 10.0) -> str:
        """Ask the bridge for POLICY; its answer (or why there is none)."""
        future = self.set_mode.call_async(set_mode_request_to_msg(RclpyFactory(), SetModeRequest(Mode.POLICY,
                                                                                                   reason=reason)))
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        if not done.wait(timeout_s):
            return f"no answer from the bridge's set_mode within {timeout_s:.0f} s"
        resp = future.result()
        return ("accepted: " if resp.accepted else "refused: ") + resp.message

    def close(self) -> None:
        self.spinner.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.thread.join(5.0)
