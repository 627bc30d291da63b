"""Live input messages -> the resampler, thread-safe: what the policy node's subscriptions call.

Readers from `tp_wam_bridge.msgs.convert` accept rclpy and rosbags messages alike, so the same routing
serves the live node, bag replay and the tests. Raw images are checked and converted on arrival (cheap);
compressed images are decoded only when a tick uses them (most frames of a 30 FPS stream never are).
"""

from __future__ import annotations

import threading
from collections import Counter
from typing import Any

from tp_policy_node.data.resampler import JOINT_SOURCES, Rejected, Resampler
from tp_wam_bridge.msgs.convert import (
    MessageError,
    compressed_to_rgb,
    image_to_rgb,
    joint_state_to_arrays,
    msg_to_hand_command,
    stamp_to_s,
)


class PolicyInputs:
    """Routes one message at a time into a shared `Resampler` under a lock.

    Every handler returns None when the message was buffered, or a sentence saying why it was not
    (malformed, out of order, duplicated): the node logs it, throttled, and counts it.
    """

    def __init__(self, resampler: Resampler, lock: threading.Lock | None = None):
        self.resampler = resampler
        self.spec = resampler.spec
        self.lock = lock or threading.Lock()
        self.received: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()
        self._joint_names = {s: self.spec.source_joints(s) for s in JOINT_SOURCES
                             if s != "scene" or self.spec.scene is not None}

    def _result(self, name: str, rejected: Rejected | None) -> str | None:
        self.received[name] += 1
        if rejected is None:
            return None
        self.refused[name] += 1
        return str(rejected)

    def _refuse(self, name: str, topic: str, exc: Exception) -> str:
        self.received[name] += 1
        self.refused[name] += 1
        return f"{name} ({topic}): message refused: {exc}"

    def on_joint_state(self, source: str, msg: Any, receive_time_s: float | None = None, topic: str = "") -> str | None:
        try:
            sample = joint_state_to_arrays(msg, self._joint_names[source])
        except MessageError as exc:
            return self._refuse(source, topic, exc)
        with self.lock:
            return self._result(source, self.resampler.push_joint_state(source, sample, receive_time_s))

    def on_hand_command_applied(self, msg: Any, receive_time_s: float | None = None, topic: str = "") -> str | None:
        name = "hand_command_applied"
        try:
            cmd = msg_to_hand_command(msg)
        except MessageError as exc:
            return self._refuse(name, topic, exc)
        with self.lock:
            return self._result(name, self.resampler.push_hand_command_applied(cmd, receive_time_s))

    def on_image(self, camera: str, msg: Any, receive_time_s: float | None = None, topic: str = "") -> str | None:
        name = f"camera {camera}"
        try:
            stamp = stamp_to_s(msg.header.stamp)
            if hasattr(msg, "format"):  # CompressedImage: decode when a tick needs the frame

                def frame(m=msg):
                    return compressed_to_rgb(m)
            else:
                frame = image_to_rgb(msg)
        except MessageError as exc:
            return self._refuse(name, topic, exc)
        with self.lock:
            return self._result(name, self.resampler.push_image(camera, stamp, frame, receive_time_s))

    def on_message(self, topic: str, msg: Any, receive_time_s: float | None = None, routes=None) -> str | None:
        """Dispatch by topic through `routes` ({topic: ('joint', source) | ('image', camera) | ('applied', '')})."""
        kind, name = (routes or {}).get(topic, (None, None))
        if kind == "joint":
            return self.on_joint_state(name, msg, receive_time_s, topic)
        if kind == "image":
            return self.on_image(name, msg, receive_time_s, topic)
        if kind == "applied":
            return self.on_hand_command_applied(msg, receive_time_s, topic)
        return None


def input_routes(topics: dict[str, str]) -> dict[str, tuple[str, str]]:
    """{'topics.follower': '/follower/joint_states', ...} -> {topic: (kind, input)} for `on_message`."""
    routes = {}
    for key, topic in topics.items():
        name = key.removeprefix("topics.")
        if name in JOINT_SOURCES:
            routes[topic] = ("joint", name)
        elif name == "hand_command_applied":
            routes[topic] = ("applied", "")
        elif name.startswith("camera."):
            routes[topic] = ("image", name.removeprefix("camera."))
    return routes
