"""Synthetic cell recordings: real rosbag2 bags with every topic of a cell spec, for tests and benchmarks.

Smooth joint trajectories, a hand that closes and opens, applied hand commands, arbitration states and camera
frames with a moving pattern, at the spec's rates and native image size, with realistic transport delays
(header stamp = capture time, log time = when the recorder got it) so header stamps of different topics arrive
out of order. Messages are produced lazily and merged in log order, so a long bag never sits in memory.

`edit` injects faults: it sees every message before it is written and may return it, a replacement, a list of
messages (duplicates) or None (drop it). The simulator (tp_wam_bridge.sim) writes physically meaningful demos;
this module only exercises the data path.
"""

from __future__ import annotations

import heapq
import itertools
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from tp_wam_bridge.cell_spec import CameraSpec, CellSpec
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.bags import BagWriter
from tp_wam_bridge.msgs.typestore import jazzy_typestore

Edit = Callable[[str, int, float, Any], Any]


@dataclass(frozen=True)
class SyntheticBagOptions:
    duration_s: float = 5.0
    t0_s: float = 1_700_000_000.0  # first header stamp [s]
    storage: Literal["mcap", "sqlite3"] = "mcap"
    joint_delay_s: float = 0.0005  # log time - header stamp
    hand_delay_s: float = 0.002
    camera_delay_s: float = 0.035
    jitter_s: float = 0.0002  # uniform jitter on header stamps of joint states
    image_size: tuple[int, int] | None = None  # (width, height); None: the spec's native size
    compressed_codec: Literal["jpeg", "png"] = "jpeg"  # for cameras whose transport is compressed
    image_encoding: str = "rgb8"
    leader: bool = True
    hand_command_applied: bool = True  # False: no applied topic at all, as a recording of the raw drivers
    arbitration: bool = True
    seed: int = 0
    custom_data: tuple[tuple[str, str], ...] = ()  # metadata.yaml custom_data pairs (e.g. the sim's tp.task)


def follower_q(t: np.ndarray, n: int = 7) -> np.ndarray:
    """The synthetic follower trajectory [rad] (T, n): smooth, different per joint."""
    t = np.asarray(t, dtype=np.float64).reshape(-1, 1)
    j = np.arange(n).reshape(1, -1)
    return 0.4 * np.sin(0.7 * (j + 1) * t + j) + 0.05 * j


def _pattern(camera: CameraSpec, size: tuple[int, int], seed: int) -> np.ndarray:
    """A clean synthetic scene twice the frame width (frames are windows sliding over it), like a sim render."""
    w, h = size
    phase = (seed + zlib.crc32(camera.name.encode())) % 97
    yy, xx = np.mgrid[0:h, 0 : 2 * w]
    base = np.stack([(xx * 3 + phase) % 256, (yy * 2 + xx // 2) % 256, ((xx // 16 + yy // 16) % 2) * 200 + 30], -1)
    return base.astype(np.uint8)


class _Stream:
    """One topic's messages in order: (log_ns, seq, topic, index, stamp_s, build)."""

    def __init__(self, topic: str, rate_hz: float, delay_s: float, opts: SyntheticBagOptions, jitter: bool):
        self.topic, self.rate_hz, self.delay_s = topic, rate_hz, delay_s
        self.opts = opts
        self.jitter = jitter

    def times(self) -> Iterator[tuple[int, float]]:
        rng = np.random.default_rng(zlib.crc32(self.topic.encode()) + self.opts.seed)
        n = int(self.opts.duration_s * self.rate_hz)
        for i in range(n):
            t = self.opts.t0_s + i / self.rate_hz
            if self.jitter and self.opts.jitter_s > 0:
                t += rng.uniform(-1, 1) * self.opts.jitter_s
            yield i, t


def write_synthetic_bag(
    path: str | Path, spec: CellSpec, options: SyntheticBagOptions | None = None, edit: Edit | None = None
) -> Path:
    """Write one synthetic demo bag of `spec`'s topics at `path` (a rosbag2 folder); returns the path."""
    o = options or SyntheticBagOptions()
    store = jazzy_typestore()
    f = cv.RosbagsFactory(store)
    streams: list[tuple[str, str, str, Iterator]] = []  # topic, msgtype, qos, iterator of (log_ns, stamp, msg)

    def joint_stream(group, rate, delay, make_q):
        s = _Stream(group.topic, rate, delay, o, jitter=True)
        names = list(group.joints)

        def gen():
            for i, t in s.times():
                q = make_q(np.array([t - o.t0_s]), len(names))[0]
                msg = cv.arrays_to_joint_state(f, t, names, q, np.zeros(len(names)), np.zeros(len(names)))
                yield i, t, t + delay, msg

        return group.topic, "sensor_msgs/msg/JointState", "default", gen()

    streams.append(joint_stream(spec.follower, spec.follower.rate_hz, o.joint_delay_s, follower_q))
    if o.leader:
        streams.append(
            joint_stream(spec.leader, spec.leader.rate_hz, o.joint_delay_s, lambda t, n: follower_q(t, n) * 0.98)
        )

    def hand_q(t, n):
        close = 0.5 * (1 - np.cos(0.5 * np.asarray(t, dtype=np.float64).reshape(-1, 1)))
        return np.concatenate([0.1 * np.ones_like(close), np.repeat(close, n - 1, axis=1)], axis=1)

    streams.append(joint_stream(spec.hand.state, spec.hand.state.rate_hz, o.hand_delay_s, hand_q))

    def applied():
        s = _Stream(spec.hand.applied_topic, spec.hand.applied_rate_hz, o.hand_delay_s, o, jitter=False)
        for i, t in s.times():
            grasp = float(np.sign(np.sin(0.5 * (t - o.t0_s)))) * 0.5
            yield i, t, t + o.hand_delay_s, cv.hand_command_to_msg(f, cv.HandCommandData(t, 0.0, grasp))

    if o.hand_command_applied:
        streams.append((spec.hand.applied_topic, "tp_msgs/msg/HandCommand", "default", applied()))

    if o.arbitration:
        def arbitration():
            s = _Stream(spec.topics.arbitration, 10.0, o.hand_delay_s, o, jitter=False)
            for i, t in s.times():
                state = cv.ArbitrationData(t, Mode.TELEOP, Mode.TELEOP, "teleop", o.t0_s, leader_linked=True)
                yield i, t, t + o.hand_delay_s, cv.arbitration_to_msg(f, state)

        streams.append((spec.topics.arbitration, "tp_msgs/msg/ArbitrationState", "transient_local", arbitration()))

    for cam in spec.cameras:
        size = o.image_size or (cam.width, cam.height)
        pattern = _pattern(cam, size, o.seed)

        def frames(cam=cam, size=size, pattern=pattern):
            s = _Stream(cam.topic, cam.fps, o.camera_delay_s, o, jitter=False)
            for i, t in s.times():
                shift = (i * 3) % size[0]
                rgb = np.ascontiguousarray(pattern[:, shift : shift + size[0]])
                if cam.transport == "compressed":
                    msg = cv.rgb_to_compressed(f, t, rgb, o.compressed_codec)
                else:
                    msg = cv.rgb_to_image(f, t, rgb, encoding="rgb8")
                    if o.image_encoding != "rgb8":
                        msg = type(msg)(**{**_fields(msg), "encoding": o.image_encoding})
                yield i, t, t + o.camera_delay_s, msg

        msgtype = "sensor_msgs/msg/CompressedImage" if cam.transport == "compressed" else "sensor_msgs/msg/Image"
        streams.append((cam.topic, msgtype, "sensor_data", frames()))

    counter = itertools.count()

    def keyed(topic, it):
        for i, stamp, log_s, msg in it:
            yield int(round(log_s * 1e9)), next(counter), topic, i, stamp, msg

    merged = heapq.merge(*(keyed(topic, it) for topic, _, _, it in streams))
    with BagWriter(path, storage=o.storage, typestore=store, custom_data=dict(o.custom_data)) as bag:
        for topic, msgtype, qos, _ in streams:
            bag.add_topic(topic, msgtype, qos)
        for log_ns, _, topic, i, stamp, msg in merged:
            out = edit(topic, i, stamp, msg) if edit is not None else msg
            for m in out if isinstance(out, list) else ([] if out is None else [out]):
                bag.write(topic, log_ns, m)
    return Path(path)


def _fields(msg: Any) -> dict:
    return {name: getattr(msg, name) for name in msg.__dataclass_fields__}


def replace_fields(msg: Any, **fields: Any) -> Any:
    """A copy of a rosbags message with some fields replaced (for fault injection)."""
    return type(msg)(**{**_fields(msg), **fields})


def restamp(msg: Any, stamp_s: float) -> Any:
    """A copy of a stamped rosbags message with another header stamp."""
    f = cv.RosbagsFactory(jazzy_typestore())
    return replace_fields(msg, header=cv.make_header(f, stamp_s, msg.header.frame_id))
