"""The `barrett_ros2` backend's ROS-free core: Barrett's ROS 2 WAM driver topics <-> cell I/O.

Barrett's driver (barrett-ros2-pkg, `wam_node`) publishes `/joint_states` (sensor_msgs/JointState: q1..q7
positions and efforts, then the hand joints) and, separately, `/wam/jointVelocity`; it takes streamed targets on
`/wam/RTJointPositionCMD` (wam_msgs/msg/RTJointPositions: joint_states = target positions, rate_limits =
per-joint rate limits) and holds position on its own after 0.5 s without targets.

It is a position-only interface: the bridge's gains and torque caps do not reach the arm, only its clamped
setpoints (which is why the core enforces its caps on the setpoint itself). The driver has no leader: TELEOP is
unavailable (the leader never links) and POLICY / HOLD work. The rclpy transport is in
nodes/barrett_ros2_backend.py; the message definition in ros2_ws/src/wam_msgs (see its README).

Messages are read by field name, so the core works on rclpy and rosbags messages alike (tests use rosbags).
"""

from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from tp_wam_bridge.cell_io import ArmState, CellCommand, CellState, HandState
from tp_wam_bridge.msgs.convert import MessageError, MessageFactory, make_header, stamp_to_s

COMMAND_TYPE = "wam_msgs/msg/RTJointPositions"
DRIVER_JOINTS = tuple(f"q{i}" for i in range(1, 8))
# Hand joints in the cell spec's order (spread, f1, f2, f3): finger 1's spread, the three inner links.
DRIVER_HAND_JOINTS = ("bhand_j11", "bhand_j12", "bhand_j22", "bhand_j32")


@dataclass(frozen=True)
class BarrettRos2Config:
    joint_states_topic: str = "/joint_states"
    joint_velocity_topic: str = "/wam/jointVelocity"  # '' = derive velocities from positions
    command_topic: str = "/wam/RTJointPositionCMD"
    driver_joints: tuple[str, ...] = DRIVER_JOINTS
    hand_joints: tuple[str, ...] = DRIVER_HAND_JOINTS  # each also matched with a '_joint' suffix
    rate_limit_rad_s: float = 1.0  # sent with every target (the driver's default limit)
    velocity_timeout_s: float = 0.02  # a /wam/jointVelocity older than this is replaced by differentiation
    velocity_filter_s: float = 0.01  # low-pass time constant of differentiated velocities


class BarrettRos2Core:
    """Joint states in, CellState out; CellCommand in, RTJointPositions fields out. Thread-safe."""

    def __init__(self, config: BarrettRos2Config | None = None, n_hand: int = 4):
        self.config = config or BarrettRos2Config()
        self.n_hand = n_hand
        self._lock = threading.Lock()
        self._follower: ArmState | None = None
        self._hand: HandState | None = None
        self._velocity: tuple[float, np.ndarray] | None = None  # (receive time, dq)
        self._dq_filtered = np.zeros(len(self.config.driver_joints))
        self._hand_prev: tuple[float, np.ndarray] | None = None
        self.messages = 0
        self.refused = 0
        self.last_error = ""

    # ------------------------------------------------------------------------------------------ inputs
    def on_joint_states(self, msg: Any, receive_t_s: float) -> None:
        """/joint_states; stamped with the receive time (the bridge's clock) so freshness is judged locally."""
        try:
            names = list(msg.name)
            arm_idx = [_index(names, n, "arm joint") for n in self.config.driver_joints]
            q = _pick(msg.position, arm_idx, names, "position")
        except MessageError as exc:
            with self._lock:
                self.refused += 1
                self.last_error = str(exc)
            return
        effort = np.asarray(msg.effort, dtype=np.float64).reshape(-1)
        tau = effort[arm_idx] if effort.size == len(names) else None
        velocity = np.asarray(msg.velocity, dtype=np.float64).reshape(-1)
        with self._lock:
            dq = self._arm_velocity(q, receive_t_s, velocity[arm_idx] if velocity.size == len(names) else None)
            self._follower = ArmState(receive_t_s, q, dq, tau)
            self._hand = self._hand_state(msg, names, receive_t_s) or self._hand
            self.messages += 1

    def on_joint_velocity(self, msg: Any, receive_t_s: float) -> None:
        """/wam/jointVelocity (JointState whose velocity field carries the 7 joint velocities)."""
        v = np.asarray(msg.velocity, dtype=np.float64).reshape(-1)
        n = len(self.config.driver_joints)
        names = list(msg.name)
        if len(names) >= n and all(j in names for j in self.config.driver_joints):
            idx = [names.index(j) for j in self.config.driver_joints]
            v = v[idx] if v.size == len(names) else v[:0]
        else:
            v = v[:n]  # the driver's velocity message may carry no names
        if v.size == n and np.all(np.isfinite(v)):
            with self._lock:
                self._velocity = (receive_t_s, v.copy())

    def _arm_velocity(self, q: np.ndarray, t: float, in_msg: np.ndarray | None) -> np.ndarray:
        if in_msg is not None and np.all(np.isfinite(in_msg)):
            return in_msg
        if self._velocity is not None and t - self._velocity[0] <= self.config.velocity_timeout_s:
            return self._velocity[1].copy()
        prev = self._follower
        if prev is not None and t > prev.stamp_s:
            raw = (q - prev.q_rad) / (t - prev.stamp_s)
            tau = self.config.velocity_filter_s
            alpha = 1.0 if tau <= 0 else 1.0 - math.exp(-(t - prev.stamp_s) / tau)
            self._dq_filtered = self._dq_filtered + alpha * (raw - self._dq_filtered)
        return self._dq_filtered.copy()

    def _hand_state(self, msg: Any, names: list[str], t: float) -> HandState | None:
        try:
            idx = [_index(names, n, "hand joint") for n in self.config.hand_joints]
        except MessageError:
            return None  # no hand on this driver
        q = _pick(msg.position, idx, names, "hand position")
        dq = np.zeros(len(idx))
        if self._hand_prev is not None and t > self._hand_prev[0]:
            dq = (q - self._hand_prev[1]) / (t - self._hand_prev[0])
        self._hand_prev = (t, q)
        return HandState(t, q, dq)

    # ------------------------------------------------------------------------------------------ cycle
    def state(self, t_s: float) -> CellState | None:
        """The newest state at bridge time t_s (None before the first joint state)."""
        with self._lock:
            f = self._follower
            hand = self._hand
        if f is None:
            return None
        if hand is None:
            hand = HandState(-math.inf, np.zeros(self.n_hand), np.zeros(self.n_hand))
        # No leader on this driver: a state that is never fresh (the bridge's leader link stays down).
        leader = ArmState(-math.inf, f.q_rad.copy(), np.zeros_like(f.q_rad))
        return CellState(t_s, f, leader, hand)

    def command_fields(self, command: CellCommand, state: CellState | None) -> tuple[np.ndarray, np.ndarray]:
        """(joint_states, rate_limits) for the follower's command; a missing or non-finite target holds."""
        n = len(self.config.driver_joints)
        q_ref = command.follower.q_ref_rad
        if q_ref is None or np.asarray(q_ref).shape != (n,) or not np.all(np.isfinite(q_ref)):
            if state is None:
                raise MessageError("no target and no measured state to hold")
            q_ref = state.follower.q_rad
        return np.asarray(q_ref, dtype=np.float64).copy(), np.full(n, self.config.rate_limit_rad_s)

    def command_message(self, factory: MessageFactory, command: CellCommand, state: CellState | None,
                        stamp_s: float) -> Any:
        joints, rates = self.command_fields(command, state)
        return factory.make(COMMAND_TYPE, header=make_header(factory, stamp_s),
                            joint_states=factory.float64_array(joints), rate_limits=factory.float64_array(rates))


def command_from_message(msg: Any) -> tuple[float, np.ndarray, np.ndarray]:
    """(stamp, joint_states, rate_limits) of an RTJointPositions message (for replay and tests)."""
    return (stamp_to_s(msg.header.stamp), np.asarray(msg.joint_states, dtype=np.float64),
            np.asarray(msg.rate_limits, dtype=np.float64))


def _index(names: list[str], name: str, what: str) -> int:
    for candidate in (name, f"{name}_joint"):
        if candidate in names:
            return names.index(candidate)
    raise MessageError(f"JointState lacks {what} {name!r} (it has {names})")


def _pick(values: Any, idx: list[int], names: list[str], label: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if arr.size != len(names):
        raise MessageError(f"JointState has {len(names)} names but {arr.size} {label} values")
    out = arr[idx]
    if not np.all(np.isfinite(out)):
        raise MessageError(f"JointState {label} is not finite: {out.tolist()}")
    return out


# ------------------------------------------------------------------------------------------------ type store
def find_wam_msgs_dir() -> Path:
    """ros2_ws/src/wam_msgs (source tree) or an installed share/wam_msgs on $AMENT_PREFIX_PATH."""
    candidates = [Path(p) / "share" / "wam_msgs" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)
                  if p]
    candidates.append(Path(__file__).resolve().parents[3] / "wam_msgs")
    for cand in candidates:
        if (cand / "msg" / "RTJointPositions.msg").is_file():
            return cand
    raise MessageError(f"cannot find wam_msgs/msg/RTJointPositions.msg; looked in {[str(c) for c in candidates]}")


@lru_cache(maxsize=1)
def wam_msgs_typestore():
    """A rosbags ROS 2 Jazzy type store with tp_msgs and wam_msgs registered (treat as read-only)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    from tp_wam_bridge.msgs.typestore import register_tp_msgs

    store = register_tp_msgs(get_typestore(Stores.ROS2_JAZZY))
    path = find_wam_msgs_dir() / "msg" / "RTJointPositions.msg"
    store.register(get_types_from_msg(path.read_text(), COMMAND_TYPE))
    return store
