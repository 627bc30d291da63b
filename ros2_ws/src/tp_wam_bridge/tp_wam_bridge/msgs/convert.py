"""Conversions between ROS messages and arrays, for rclpy messages and rosbags messages alike.

Readers (`*_to_*` taking a message) only access fields by their ROS names, so they accept an rclpy message,
a rosbags message object or anything shaped like one. Writers build messages through a `MessageFactory`,
which knows how its message library wants nested messages and arrays built:
`RosbagsFactory` (here, for bags and tests) and the rclpy factory in the node adapters.

Time is carried as float seconds in the cores (double precision resolves 0.2 us at today's epoch) and as
integer nanoseconds where bags need it exactly.

Every reader raises `MessageError` (a ValueError) that says which message type and what is wrong.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import cv2
import numpy as np

from tp_wam_bridge.modes import Mode


class MessageError(ValueError):
    """A message cannot be converted: wrong names, sizes, encodings or values."""


# ----------------------------------------------------------------------------------------- factories
class MessageFactory(Protocol):
    """Builds messages of one message library (rosbags or rclpy)."""

    def make(self, ros_type: str, **fields: Any) -> Any:
        """A message of type `ros_type` (e.g. 'sensor_msgs/msg/JointState') with these fields."""

    def float64_array(self, values: np.ndarray) -> Any:
        """A float64[] field value."""

    def uint8_array(self, values: np.ndarray) -> Any:
        """A uint8[] field value (image bytes)."""


class RosbagsFactory:
    """MessageFactory for rosbags message classes (primitive arrays are numpy arrays there)."""

    def __init__(self, typestore=None):
        if typestore is None:
            from tp_wam_bridge.msgs.typestore import jazzy_typestore

            typestore = jazzy_typestore()
        self.typestore = typestore

    def make(self, ros_type: str, **fields: Any) -> Any:
        return self.typestore.types[ros_type](**fields)

    def float64_array(self, values: np.ndarray) -> Any:
        return np.ascontiguousarray(values, dtype=np.float64).reshape(-1)

    def uint8_array(self, values: np.ndarray) -> Any:
        return np.ascontiguousarray(values, dtype=np.uint8).reshape(-1)


# ----------------------------------------------------------------------------------------- time
def stamp_to_ns(stamp: Any) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_to_s(stamp: Any) -> float:
    """builtin_interfaces/Time -> float seconds."""
    return int(stamp.sec) + int(stamp.nanosec) * 1e-9


def make_time(factory: MessageFactory, t_s: float | None = None, t_ns: int | None = None) -> Any:
    """builtin_interfaces/Time from float seconds or integer nanoseconds (exactly one of them)."""
    if t_ns is None:
        if t_s is None or not np.isfinite(t_s):
            raise MessageError(f"cannot stamp a message with time {t_s!r}")
        t_ns = int(round(t_s * 1e9))
    if t_ns < 0:
        raise MessageError(f"cannot stamp a message with negative time {t_ns} ns")
    sec, nanosec = divmod(int(t_ns), 1_000_000_000)
    return factory.make("builtin_interfaces/msg/Time", sec=sec, nanosec=nanosec)


def make_header(factory: MessageFactory, t_s: float | None = None, frame_id: str = "", t_ns: int | None = None):
    return factory.make("std_msgs/msg/Header", stamp=make_time(factory, t_s, t_ns), frame_id=frame_id)


def _msg_name(msg: Any) -> str:
    return getattr(msg, "__msgtype__", None) or type(msg).__name__


# ----------------------------------------------------------------------------------------- JointState
@dataclass(frozen=True)
class JointSample:
    """One JointState reduced to the requested joints, in the requested order."""

    stamp_s: float
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray | None = None  # None when the message carries no velocities
    effort: np.ndarray | None = None


def joint_state_to_arrays(msg: Any, names: Sequence[str], allow_nan: bool = False) -> JointSample:
    """Pick joints `names` out of a sensor_msgs/JointState by name (messages may carry extra joints).

    velocity/effort may be empty in ROS (not measured): they are returned as None then. A message whose
    arrays are shorter than its name list, that lacks a requested joint or names one twice is refused.
    """
    msg_names = list(msg.name)
    index = {}
    for i, n in enumerate(msg_names):
        if n in index:
            raise MessageError(f"JointState names joint {n!r} twice")
        index[n] = i
    missing = [n for n in names if n not in index]
    if missing:
        raise MessageError(f"JointState lacks joints {missing} (it has {msg_names})")
    cols = np.fromiter((index[n] for n in names), dtype=np.intp, count=len(names))

    def pick(values: Any, label: str, required: bool) -> np.ndarray | None:
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
        if arr.size == 0 and not required:
            return None
        if arr.size != len(msg_names):
            raise MessageError(f"JointState has {len(msg_names)} names but {arr.size} {label} values")
        out = arr[cols]
        if not allow_nan and not np.all(np.isfinite(out)):
            bad = [names[i] for i in np.flatnonzero(~np.isfinite(out))]
            raise MessageError(f"JointState {label} is not finite for joints {bad}")
        return out

    return JointSample(
        stamp_s=stamp_to_s(msg.header.stamp),
        names=tuple(names),
        position=pick(msg.position, "position", True),
        velocity=pick(msg.velocity, "velocity", False),
        effort=pick(msg.effort, "effort", False),
    )


def arrays_to_joint_state(
    factory: MessageFactory,
    stamp_s: float,
    names: Sequence[str],
    position: np.ndarray,
    velocity: np.ndarray | None = None,
    effort: np.ndarray | None = None,
    frame_id: str = "",
    stamp_ns: int | None = None,
) -> Any:
    """Build a sensor_msgs/JointState; velocity/effort None become empty arrays (ROS: not measured)."""
    n = len(names)
    arrays = {}
    for label, values in (("position", position), ("velocity", velocity), ("effort", effort)):
        arr = np.zeros(0) if values is None else np.asarray(values, dtype=np.float64).reshape(-1)
        if values is not None and arr.size != n:
            raise MessageError(f"JointState {label} has {arr.size} values for {n} joints")
        arrays[label] = factory.float64_array(arr)
    return factory.make(
        "sensor_msgs/msg/JointState",
        header=make_header(factory, stamp_s, frame_id, stamp_ns),
        name=list(names),
        **arrays,
    )


# ----------------------------------------------------------------------------------------- Image
_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}


def image_to_array(msg: Any) -> np.ndarray:
    """sensor_msgs/Image -> uint8 array (H, W, C) in the message's own channel order (C = 1, 3 or 4).

    Honours `step` (row stride in bytes, which may include padding after each row).
    """
    encoding = str(msg.encoding).lower()
    if encoding not in _CHANNELS:
        raise MessageError(f"Image encoding {msg.encoding!r} is not supported (supported: {sorted(_CHANNELS)})")
    ch = _CHANNELS[encoding]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise MessageError(f"Image has size {w}x{h}")
    if step < w * ch:
        raise MessageError(f"Image step {step} is smaller than width * channels = {w * ch} for {encoding}")
    data = np.frombuffer(_as_bytes(msg.data), dtype=np.uint8)
    if data.size < step * h:
        raise MessageError(f"Image data has {data.size} bytes, expected step * height = {step * h}")
    rows = data[: step * h].reshape(h, step)[:, : w * ch]
    return rows.reshape(h, w, ch)


def image_to_rgb(msg: Any) -> np.ndarray:
    """sensor_msgs/Image -> uint8 RGB array (H, W, 3) whatever its encoding (mono is replicated)."""
    return _to_rgb(image_to_array(msg), str(msg.encoding).lower())


def _to_rgb(arr: np.ndarray, order: str) -> np.ndarray:
    ch = arr.shape[2] if arr.ndim == 3 else 1
    if ch == 1:
        return np.repeat(arr.reshape(arr.shape[0], arr.shape[1], 1), 3, axis=2)
    if order.startswith("bgr"):
        return np.ascontiguousarray(arr[:, :, 2::-1])
    return np.ascontiguousarray(arr[:, :, :3])


def rgb_to_image(
    factory: MessageFactory,
    stamp_s: float,
    rgb: np.ndarray,
    encoding: str = "rgb8",
    frame_id: str = "",
    stamp_ns: int | None = None,
) -> Any:
    """uint8 RGB (H, W, 3) -> sensor_msgs/Image in `encoding` (rgb8, bgr8 or mono8), tightly packed."""
    rgb = _check_rgb(rgb)
    if encoding == "rgb8":
        pixels = rgb
    elif encoding == "bgr8":
        pixels = rgb[:, :, ::-1]
    elif encoding == "mono8":
        pixels = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    else:
        raise MessageError(f"cannot write Image encoding {encoding!r} (use rgb8, bgr8 or mono8)")
    h, w = rgb.shape[:2]
    return factory.make(
        "sensor_msgs/msg/Image",
        header=make_header(factory, stamp_s, frame_id, stamp_ns),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=w * _CHANNELS[encoding],
        data=factory.uint8_array(np.ascontiguousarray(pixels)),
    )


def _check_rgb(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise MessageError(f"expected a uint8 (H, W, 3) RGB image, got {rgb.dtype} {rgb.shape}")
    return rgb


def _as_bytes(data: Any) -> Any:
    if isinstance(data, (bytes, bytearray, memoryview, np.ndarray)):
        return data
    return bytes(data)  # array.array('B') or a list of ints (rclpy)


# ----------------------------------------------------------------------------------------- CompressedImage
@dataclass(frozen=True)
class CompressedFormat:
    """A parsed image_transport format string, e.g. 'rgb8; jpeg compressed bgr8'."""

    original: str  # encoding of the image before compression ('' if the string does not say)
    codec: str  # 'jpeg' or 'png'
    stored: str  # channel order of the compressed pixels ('bgr8' by OpenCV convention)


def parse_compressed_format(fmt: str) -> CompressedFormat:
    """Parse a sensor_msgs/CompressedImage format: 'jpeg', 'png' or '<enc>; <codec> compressed <enc>'."""
    text = str(fmt).strip().lower()
    original, _, rest = text.partition(";")
    if not rest:
        rest, original = original, ""
    parts = rest.split()
    codec = parts[0] if parts else ""
    if codec == "jpg":
        codec = "jpeg"
    if codec not in ("jpeg", "png") or "compresseddepth" in text:
        raise MessageError(f"CompressedImage format {fmt!r} is not supported (jpeg or png colour/mono images)")
    stored = parts[2] if len(parts) >= 3 and parts[1] == "compressed" else ""
    original = original.strip()
    if original and original not in _CHANNELS:
        raise MessageError(f"CompressedImage format {fmt!r}: unsupported original encoding {original!r}")
    if not stored:
        stored = "mono8" if original == "mono8" else "bgr8"
    return CompressedFormat(original=original, codec=codec, stored=stored)


def compressed_to_rgb(msg: Any) -> np.ndarray:
    """sensor_msgs/CompressedImage (jpeg or png) -> uint8 RGB array (H, W, 3)."""
    fmt = parse_compressed_format(msg.format)
    buf = np.frombuffer(_as_bytes(msg.data), dtype=np.uint8)
    if buf.size == 0:
        raise MessageError("CompressedImage has no data")
    arr = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise MessageError(f"CompressedImage ({msg.format!r}, {buf.size} bytes) cannot be decoded")
    if arr.dtype != np.uint8:
        raise MessageError(f"CompressedImage decodes to {arr.dtype}; only 8-bit images are supported")
    # OpenCV decodes into the channel order the pixels were encoded in (BGR unless stored says rgb).
    return _to_rgb(arr, "rgb" if fmt.stored.startswith("rgb") else "bgr")


def rgb_to_compressed(
    factory: MessageFactory,
    stamp_s: float,
    rgb: np.ndarray,
    codec: str = "jpeg",
    quality: int = 90,
    frame_id: str = "",
    stamp_ns: int | None = None,
) -> Any:
    """uint8 RGB (H, W, 3) -> sensor_msgs/CompressedImage, format 'rgb8; <codec> compressed bgr8'."""
    rgb = _check_rgb(rgb)
    if codec not in ("jpeg", "png"):
        raise MessageError(f"cannot compress with {codec!r} (use jpeg or png)")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if codec == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, buf = cv2.imencode(".jpg" if codec == "jpeg" else ".png", rgb[:, :, ::-1], params)
    if not ok:
        raise MessageError(f"OpenCV could not encode a {rgb.shape} image as {codec}")
    return factory.make(
        "sensor_msgs/msg/CompressedImage",
        header=make_header(factory, stamp_s, frame_id, stamp_ns),
        format=f"rgb8; {codec} compressed bgr8",
        data=factory.uint8_array(buf.reshape(-1)),
    )


def image_msg_to_rgb(msg: Any) -> np.ndarray:
    """Either image type -> RGB: CompressedImage has `format`, Image has `encoding`."""
    return compressed_to_rgb(msg) if hasattr(msg, "format") else image_to_rgb(msg)


# ----------------------------------------------------------------------------------------- ActionChunk
@dataclass(frozen=True)
class ChunkData:
    """An ActionChunk as arrays. Row i is meant for stamp_s + (i - first_future_index + 1) * step_period_s."""

    stamp_s: float  # observation time the chunk was computed from
    joint_names: tuple[str, ...]
    positions: np.ndarray  # (H, D)
    step_period_s: float
    first_future_index: int
    execute_steps: int
    sequence: int = 0
    inference_latency_s: float = 0.0

    @property
    def horizon(self) -> int:
        return int(self.positions.shape[0])

    @property
    def dof(self) -> int:
        return int(self.positions.shape[1])

    def row_times_s(self) -> np.ndarray:
        """Absolute time of each row [s]."""
        steps = np.arange(self.horizon) - self.first_future_index + 1
        return self.stamp_s + steps * self.step_period_s


def chunk_to_msg(factory: MessageFactory, chunk: ChunkData, stamp_ns: int | None = None) -> Any:
    pos = np.asarray(chunk.positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != len(chunk.joint_names):
        raise MessageError(f"ActionChunk positions {pos.shape} do not match {len(chunk.joint_names)} joint names")
    return factory.make(
        "tp_msgs/msg/ActionChunk",
        header=make_header(factory, chunk.stamp_s, "", stamp_ns),
        joint_names=list(chunk.joint_names),
        horizon=pos.shape[0],
        dof=pos.shape[1],
        step_period_s=float(chunk.step_period_s),
        positions=factory.float64_array(pos.reshape(-1)),
        first_future_index=int(chunk.first_future_index),
        execute_steps=int(chunk.execute_steps),
        sequence=int(chunk.sequence),
        inference_latency_s=float(chunk.inference_latency_s),
    )


def msg_to_chunk(msg: Any) -> ChunkData:
    """tp_msgs/ActionChunk -> ChunkData, checking its structure (values are checked by the executor)."""
    h, d = int(msg.horizon), int(msg.dof)
    names = tuple(msg.joint_names)
    pos = np.asarray(msg.positions, dtype=np.float64).reshape(-1)
    if h <= 0 or d <= 0:
        raise MessageError(f"ActionChunk has horizon {h} and dof {d}; both must be > 0")
    if len(names) != d:
        raise MessageError(f"ActionChunk dof {d} != {len(names)} joint names")
    if pos.size != h * d:
        raise MessageError(f"ActionChunk has {pos.size} positions, expected horizon * dof = {h * d}")
    ffi, k = int(msg.first_future_index), int(msg.execute_steps)
    if ffi >= h:
        raise MessageError(f"ActionChunk first_future_index {ffi} >= horizon {h}")
    if k <= 0 or ffi + k > h:
        raise MessageError(f"ActionChunk execute_steps {k} does not fit horizon {h} after index {ffi}")
    if not float(msg.step_period_s) > 0:
        raise MessageError(f"ActionChunk step_period_s {msg.step_period_s} must be > 0")
    return ChunkData(
        stamp_s=stamp_to_s(msg.header.stamp),
        joint_names=names,
        positions=pos.reshape(h, d).copy(),
        step_period_s=float(msg.step_period_s),
        first_future_index=ffi,
        execute_steps=k,
        sequence=int(msg.sequence),
        inference_latency_s=float(msg.inference_latency_s),
    )


# ----------------------------------------------------------------------------------------- HandCommand
@dataclass(frozen=True)
class HandCommandData:
    stamp_s: float
    spread_velocity_rad_s: float
    grasp_velocity_rad_s: float

    def as_array(self) -> np.ndarray:
        """The two state-vector columns (bhand_spread_vel, bhand_grasp_vel)."""
        return np.array([self.spread_velocity_rad_s, self.grasp_velocity_rad_s])


def hand_command_to_msg(factory: MessageFactory, cmd: HandCommandData, stamp_ns: int | None = None) -> Any:
    return factory.make(
        "tp_msgs/msg/HandCommand",
        header=make_header(factory, cmd.stamp_s, "", stamp_ns),
        spread_velocity_rad_s=float(cmd.spread_velocity_rad_s),
        grasp_velocity_rad_s=float(cmd.grasp_velocity_rad_s),
    )


def msg_to_hand_command(msg: Any) -> HandCommandData:
    spread, grasp = float(msg.spread_velocity_rad_s), float(msg.grasp_velocity_rad_s)
    if not (np.isfinite(spread) and np.isfinite(grasp)):
        raise MessageError(f"HandCommand is not finite: spread {spread}, grasp {grasp}")
    return HandCommandData(stamp_to_s(msg.header.stamp), spread, grasp)


# ----------------------------------------------------------------------------------------- ArbitrationState
@dataclass(frozen=True)
class ArbitrationData:
    stamp_s: float
    mode: Mode
    requested_mode: Mode
    reason: str
    last_change_s: float
    transitions: int = 0
    leader_linked: bool = False
    chunk_age_s: float = -1.0  # negative: no chunk yet
    takeover: float = 0.0
    policy_authority: float = 0.0
    rejected_chunks: int = 0


def arbitration_to_msg(factory: MessageFactory, state: ArbitrationData) -> Any:
    return factory.make(
        "tp_msgs/msg/ArbitrationState",
        header=make_header(factory, state.stamp_s),
        mode=int(state.mode),
        requested_mode=int(state.requested_mode),
        reason=state.reason,
        last_change=make_time(factory, state.last_change_s),
        transitions=int(state.transitions),
        leader_linked=bool(state.leader_linked),
        chunk_age_s=float(state.chunk_age_s),
        takeover=float(state.takeover),
        policy_authority=float(state.policy_authority),
        rejected_chunks=int(state.rejected_chunks),
    )


def _mode(value: Any, label: str) -> Mode:
    try:
        return Mode(int(value))
    except ValueError:
        raise MessageError(f"{label} {value} is not a mode (TELEOP=0, POLICY=1, HOLD=2, ESTOP=3)") from None


def msg_to_arbitration(msg: Any) -> ArbitrationData:
    return ArbitrationData(
        stamp_s=stamp_to_s(msg.header.stamp),
        mode=_mode(msg.mode, "ArbitrationState.mode"),
        requested_mode=_mode(msg.requested_mode, "ArbitrationState.requested_mode"),
        reason=str(msg.reason),
        last_change_s=stamp_to_s(msg.last_change),
        transitions=int(msg.transitions),
        leader_linked=bool(msg.leader_linked),
        chunk_age_s=float(msg.chunk_age_s),
        takeover=float(msg.takeover),
        policy_authority=float(msg.policy_authority),
        rejected_chunks=int(msg.rejected_chunks),
    )


# ----------------------------------------------------------------------------------------- flat status messages
_CASTS = {"int": int, "float": float, "bool": bool, "str": str}


def _flat_to_msg(factory: MessageFactory, ros_type: str, data) -> Any:
    """A message of a header (stamped `data.stamp_s`) and scalar fields named as `data`'s dataclass fields."""
    values = {f.name: _CASTS[f.type](getattr(data, f.name)) for f in dataclasses.fields(data) if f.name != "stamp_s"}
    return factory.make(ros_type, header=make_header(factory, data.stamp_s), **values)


def _msg_to_flat(cls, msg: Any):
    values = {f.name: _CASTS[f.type](getattr(msg, f.name)) for f in dataclasses.fields(cls) if f.name != "stamp_s"}
    return cls(stamp_s=stamp_to_s(msg.header.stamp), **values)


@dataclass(frozen=True)
class PolicyStatusData:
    """tp_msgs/PolicyStatus: the policy node's tick (its liveness signal and its schedule)."""

    stamp_s: float
    tick: int
    published: bool
    last_sequence: int  # -1: none yet
    replan: str
    time_left_s: float
    replan_lead_s: float
    expected_delay_s: float
    problem: str = ""


def policy_status_to_msg(factory: MessageFactory, status: PolicyStatusData) -> Any:
    return _flat_to_msg(factory, "tp_msgs/msg/PolicyStatus", status)


def msg_to_policy_status(msg: Any) -> PolicyStatusData:
    return _msg_to_flat(PolicyStatusData, msg)


@dataclass(frozen=True)
class TaskStatusData:
    """tp_msgs/TaskStatus: the simulated cell's task as the scene judges it."""

    stamp_s: float
    task: str
    seed: int
    phase: str
    phase_index: int
    mug_state: str
    success_now: bool
    done: bool
    success: bool
    end_reason: str
    elapsed_s: float


def task_status_to_msg(factory: MessageFactory, status: TaskStatusData) -> Any:
    return _flat_to_msg(factory, "tp_msgs/msg/TaskStatus", status)


def msg_to_task_status(msg: Any) -> TaskStatusData:
    return _msg_to_flat(TaskStatusData, msg)


# ----------------------------------------------------------------------------------------- SetMode
@dataclass(frozen=True)
class SetModeRequest:
    mode: Mode
    reset_estop: bool = False
    reason: str = ""


@dataclass(frozen=True)
class SetModeResponse:
    accepted: bool
    mode: Mode
    message: str = ""


def msg_to_set_mode_request(msg: Any) -> SetModeRequest:
    return SetModeRequest(_mode(msg.mode, "SetMode.mode"), bool(msg.reset_estop), str(msg.reason))


def set_mode_request_to_msg(factory: MessageFactory, req: SetModeRequest) -> Any:
    return factory.make(
        "tp_msgs/srv/SetMode_Request", mode=int(req.mode), reset_estop=bool(req.reset_estop), reason=req.reason
    )


def set_mode_response_to_msg(factory: MessageFactory, resp: SetModeResponse) -> Any:
    return factory.make(
        "tp_msgs/srv/SetMode_Response", accepted=bool(resp.accepted), mode=int(resp.mode), message=resp.message
    )


def msg_to_set_mode_response(msg: Any) -> SetModeResponse:
    return SetModeResponse(bool(msg.accepted), _mode(msg.mode, "SetMode_Response.mode"), str(msg.message))
