"""Bridge configuration: gains, torque caps, limits, timeouts and the authority law, as frozen dataclasses.

Defaults are the figures of wam_facts.md (lab teleop gains, lab policy-execution gains and torque clamp,
20 ms link-loss timeout, the lab's sigmoid authority law with tau_max = (7, 5, 3, 2) N m); where the facts are
silent (wrist feedback stiffness, executor jerk limits, ramps) the value is ours and says so in its comment.
`bridge_default.yaml` beside this module holds the same values (a test keeps the two equal); load a modified
copy with `load_bridge_config(path)`.

Follower vectors have 7 entries (wam_j1..wam_j7), leader J1-J4 vectors 4, leader wrist vectors 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

from tp_wam_bridge.config_io import ConfigError, from_dict, read_mapping

Vec7 = tuple[float, float, float, float, float, float, float]
Vec4 = tuple[float, float, float, float]
Vec3 = tuple[float, float, float]


def _positive(values, key: str) -> None:
    for i, v in enumerate(values):
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(f"{key}[{i}]", f"must be > 0 and finite, got {v}")


@dataclass(frozen=True)
class TeleopConfig:
    """Leader-follower coupling (TELEOP, and the leader side in every mode)."""

    # Follower PD toward the leader (lab teleop gains); J5-J7 track the wrist-orientation solution.
    follower_kp: Vec7 = (750.0, 1000.0, 400.0, 200.0, 10.0, 10.0, 2.5)
    follower_kd: Vec7 = (8.3, 8.0, 3.3, 0.8, 0.5, 0.5, 0.05)
    follower_torque_cap_nm: Vec7 = (25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0)  # libbarrett stock caps
    # Leader J1-J4 PD toward the follower (lab gains) and its caps.
    leader_kp: Vec4 = (900.0, 1000.0, 400.0, 200.0)
    leader_kd: Vec4 = (10.0, 6.0, 3.3, 0.8)
    leader_torque_cap_nm: Vec4 = (25.0, 20.0, 15.0, 15.0)
    # Orientation-error feedback to the exoskeleton wrist (not in the facts: ours, felt but back-drivable).
    wrist_feedback_stiffness_nm_rad: float = 3.0
    wrist_feedback_damping_nms_rad: float = 0.05
    wrist_feedback_cap_nm: Vec3 = (2.0, 2.0, 2.0)
    # Wrist orientation matching (damped least squares on J5-J7, warm-started every cycle).
    wrist_ik_iterations: int = 3
    wrist_ik_max_damping: float = 0.08  # lambda at a singularity [rad]
    wrist_ik_singular_value: float = 0.15  # damping fades in below this smallest singular value
    wrist_ik_max_step_rad: float = 0.3  # per iteration, per joint
    wrist_max_velocity_rad_s: float = 3.0  # the J5-J7 solution moves at most this fast (near the singularity)
    # Link: no fresh leader state for link_timeout_s unlinks; fresh state for relink_after_s re-links.
    link_timeout_s: float = 0.020
    relink_after_s: float = 0.010
    # Engaging the coupling: the follower's reference blends (quintic in time) from its last reference,
    # braked jerk-limited, to the moving leader target, over max(sync_min_s, largest gap / sync velocity);
    # the leader's pull engages once the arms are close and ramps in.
    sync_velocity_rad_s: Vec7 = (0.5, 0.5, 0.5, 0.5, 1.0, 1.0, 1.0)
    sync_min_s: float = 0.2
    sync_max_acceleration_rad_s2: Vec7 = (8.0, 8.0, 8.0, 8.0, 15.0, 15.0, 15.0)
    sync_max_jerk_rad_s3: Vec7 = (100.0, 100.0, 100.0, 100.0, 200.0, 200.0, 200.0)
    leader_engage_tolerance_rad: float = 0.1  # J1-J4 distance and wrist orientation error
    leader_engage_ramp_s: float = 0.25

    def validate(self) -> None:
        for key in ("follower_kp", "follower_kd", "follower_torque_cap_nm", "leader_kp", "leader_kd",
                    "leader_torque_cap_nm", "wrist_feedback_cap_nm", "sync_velocity_rad_s",
                    "sync_max_acceleration_rad_s2", "sync_max_jerk_rad_s3"):
            _positive(getattr(self, key), key)
        for key in ("wrist_feedback_stiffness_nm_rad", "wrist_feedback_damping_nms_rad", "relink_after_s"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) >= 0):
                raise ConfigError(key, f"must be >= 0, got {getattr(self, key)}")
        for key in ("wrist_ik_max_damping", "wrist_ik_singular_value", "wrist_ik_max_step_rad",
                    "wrist_max_velocity_rad_s", "link_timeout_s", "sync_min_s", "leader_engage_tolerance_rad",
                    "leader_engage_ramp_s"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) > 0):
                raise ConfigError(key, f"must be > 0, got {getattr(self, key)}")
        if self.wrist_ik_iterations < 1:
            raise ConfigError("wrist_ik_iterations", f"must be >= 1, got {self.wrist_ik_iterations}")


@dataclass(frozen=True)
class ExecutorConfig:
    """Chunk execution (POLICY): validation, jerk-limited streaming, setpoint clamps."""

    # Lab policy-execution gains and torque clamp.
    kp: Vec7 = (140.0, 140.0, 120.0, 120.0, 5.0, 5.0, 5.0)
    kd: Vec7 = (3.0, 3.0, 1.5, 0.8, 0.05, 0.05, 0.05)
    torque_cap_nm: Vec7 = (8.0, 8.0, 5.0, 5.0, 0.9, 0.9, 0.5)
    max_deviation_rad: float = 0.05  # each 500 Hz setpoint stays within this of the measured state (lab)
    # Ruckig limits (Barrett's driver rate-limits streamed targets to 1 rad/s; acceleration/jerk are ours).
    max_velocity_rad_s: Vec7 = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    max_acceleration_rad_s2: Vec7 = (10.0, 10.0, 10.0, 10.0, 20.0, 20.0, 20.0)
    max_jerk_rad_s3: Vec7 = (200.0, 200.0, 200.0, 200.0, 400.0, 400.0, 400.0)
    # Chunk acceptance.
    # A chunk older than this (now - observation stamp) is stale. Receding horizon keeps a chunk in use until its
    # K executed rows run out (0.8 s at K = 8 and 10 Hz, then the next one arrives): the bound lies above that.
    chunk_timeout_s: float = 1.5
    # POLICY holds once the chunk in use has had no successor for this long after its last executed row (the
    # stream plays the chunk's own further rows meanwhile): a policy that stops replanning stops the arm.
    used_up_grace_s: float = 0.2
    future_tolerance_s: float = 0.05  # a chunk stamped further in the future than this is refused (clock skew)
    limit_tolerance_rad: float = 0.05  # a target beyond a joint limit by more is refused; less is clamped
    limit_margin_rad: float = 0.01  # setpoints are kept this far inside the joint limits
    min_future_rows: int = 1  # rows that must still lie in the future when the chunk arrives
    # Precise tracking at the soft gains (executor.py, "The tracking law"): feed-forward torques and a bounded
    # integral, all inside the torque clamp and scaled by the authority like the PD torque.
    # Integral on the stream's position error [N m/(rad s)]; 0 turns it off. Ours: ki/kp = 1 /s on J1-J4, 2 /s on
    # the wrist (twice that on J1-J4 rings on the simulated cell while the operator's share blends in).
    ki: Vec7 = (140.0, 140.0, 120.0, 120.0, 10.0, 10.0, 10.0)
    # |integral torque| bound: the arm's Coulomb friction plus a held mug's weight on J2/J4, well inside the cap.
    integral_limit_nm: Vec7 = (2.0, 3.0, 1.5, 2.0, 0.3, 0.3, 0.15)
    # It grows only while the error is below this, per joint (a push that holds the arm further off stops it;
    # it may still unwind). The wrist's kp is 5: its band is wider for the same torque.
    integral_band_rad: Vec7 = (0.03, 0.03, 0.03, 0.03, 0.08, 0.08, 0.08)
    # ... and only on joints where the policy's authority (authority.py) is at least this: an operator leaning on
    # the leader stops it. Not 1: the push estimate reads part of the coupling's own lag as a light push
    # (authority ~0.94 at rest with nobody at the leader, issue 16), which would stop it for good.
    integral_min_authority: float = 0.9
    # Friction feed-forward tau_c tanh(dq_ref / band) + b dq_ref: the simulated cell's joint friction
    # (sim/config.py ArmSimConfig); on the cell put the identified values here (zeros turn it off).
    friction_coulomb_nm: Vec7 = (1.0, 1.0, 0.5, 0.5, 0.1, 0.1, 0.05)
    friction_viscous_nm_s: Vec7 = (1.5, 1.5, 0.8, 0.8, 0.15, 0.15, 0.05)
    friction_velocity_band_rad_s: float = 0.02
    # Inertia feed-forward M(q) ddq_ref + C(q, dq_ref) dq_ref from the follower model (gravity is the backend's).
    inertia_feedforward: bool = True
    # The whole feed-forward (friction + inertia + integral) stays within this fraction of the torque cap, so
    # the PD keeps the rest of the cap for feedback (the clamp bounds the sum).
    feedforward_cap_fraction: float = 0.5

    def validate(self) -> None:
        for key in ("kp", "kd", "torque_cap_nm", "max_velocity_rad_s", "max_acceleration_rad_s2", "max_jerk_rad_s3"):
            _positive(getattr(self, key), key)
        for key in ("ki", "integral_limit_nm", "friction_coulomb_nm", "friction_viscous_nm_s"):
            for i, v in enumerate(getattr(self, key)):
                if not (math.isfinite(v) and v >= 0):
                    raise ConfigError(f"{key}[{i}]", f"must be >= 0 and finite, got {v}")
        for i, (lim, cap) in enumerate(zip(self.integral_limit_nm, self.torque_cap_nm)):
            if lim > cap:
                raise ConfigError(f"integral_limit_nm[{i}]", f"{lim} N m exceeds the torque cap {cap} N m")
        _positive(self.integral_band_rad, "integral_band_rad")
        if not 0.0 <= self.feedforward_cap_fraction <= 1.0:
            raise ConfigError("feedforward_cap_fraction", f"must lie in [0, 1], got {self.feedforward_cap_fraction}")
        if not 0.0 < self.integral_min_authority <= 1.0:
            raise ConfigError("integral_min_authority", f"must lie in (0, 1], got {self.integral_min_authority}")
        if not (math.isfinite(self.friction_velocity_band_rad_s) and self.friction_velocity_band_rad_s > 0):
            raise ConfigError("friction_velocity_band_rad_s", f"must be > 0, got {self.friction_velocity_band_rad_s}")
        for key in ("max_deviation_rad", "chunk_timeout_s", "future_tolerance_s"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) > 0):
                raise ConfigError(key, f"must be > 0, got {getattr(self, key)}")
        for key in ("limit_tolerance_rad", "limit_margin_rad"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) >= 0):
                raise ConfigError(key, f"must be >= 0, got {getattr(self, key)}")
        if self.min_future_rows < 1:
            raise ConfigError("min_future_rows", f"must be >= 1, got {self.min_future_rows}")
        if not (math.isfinite(self.used_up_grace_s) and self.used_up_grace_s >= 0):
            raise ConfigError("used_up_grace_s", f"must be >= 0, got {self.used_up_grace_s}")


def position_only(config: ExecutorConfig) -> ExecutorConfig:
    """The executor law for a position-only backend (Barrett's ROS 2 driver): no torque terms. Its feed-forward
    cannot reach the arm there, and the torque clamp would shift the position target by -feed-forward / kp,
    which a position servo follows (a runaway, not a torque)."""
    z = (0.0,) * 7
    return replace(config, ki=z, friction_coulomb_nm=z, friction_viscous_nm_s=z, inertia_feedforward=False)


@dataclass(frozen=True)
class HoldConfig:
    """HOLD and ESTOP: brake jerk-limited from the last setpoint, then hold it."""

    kp: Vec7 = (750.0, 1000.0, 400.0, 200.0, 10.0, 10.0, 2.5)  # the lab's teleop follower gains
    kd: Vec7 = (8.3, 8.0, 3.3, 0.8, 0.5, 0.5, 0.05)
    torque_cap_nm: Vec7 = (25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0)
    max_acceleration_rad_s2: Vec7 = (8.0, 8.0, 8.0, 8.0, 15.0, 15.0, 15.0)
    max_jerk_rad_s3: Vec7 = (100.0, 100.0, 100.0, 100.0, 200.0, 200.0, 200.0)

    def validate(self) -> None:
        for key in ("kp", "kd", "torque_cap_nm", "max_acceleration_rad_s2", "max_jerk_rad_s3"):
            _positive(getattr(self, key), key)


@dataclass(frozen=True)
class ArbitrationConfig:
    """Mode decisions at rate_hz, the operator-takeover law and the hand-over ramps."""

    rate_hz: float = 10.0
    initial_mode: str = "TELEOP"  # requested mode at start: TELEOP, POLICY or HOLD
    # Lab authority law, per joint J1-J4: a = 1 / (1 + exp(6 |tau_human| / tau_max - 3)).
    takeover_tau_max_nm: Vec4 = (7.0, 5.0, 3.0, 2.0)
    authority_normalized: bool = True  # divide the law by its value at rest, so no push = full authority
    takeover_authority: float = 0.25  # any joint's authority below this hands the arm to the operator
    push_filter_s: float = 0.02  # time constant of the low-pass on the operator's push estimate
    # The push is what the leader's coupling holds against, minus the torque the leader's own motion needs
    # (inverse dynamics of the leader model at its measured, filtered acceleration) ...
    push_model_compensation: bool = True
    push_accel_filter_s: float = 0.01
    # ... minus a dead band for what the model misses (joint friction; the simulated leader has 1, 1, 0.5,
    # 0.5 N m of Coulomb friction, a cable-driven WAM similar): only the push beyond it counts.
    push_deadband_nm: Vec4 = (1.0, 1.0, 0.5, 0.5)
    gain_ramp_s: float = 0.2  # gains move linearly from the old mode's to the new mode's over this time
    auto_resume_teleop: bool = True  # a restored link returns HOLD to TELEOP when TELEOP is requested
    follower_timeout_s: float = 0.05  # no fresh follower state for this long holds the arm
    # POLICY holds when the policy node's status (tp_msgs/PolicyStatus, published at every 10 Hz tick) has not
    # arrived for this long, whatever rows the chunk in use has left, checked every cycle: a killed or hung policy
    # node stops the arm within this plus one status period of its last status, i.e. within 0.5 s of its end.
    # 0 turns the liveness check off (chunks then need no status beside them).
    policy_timeout_s: float = 0.4

    def validate(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError("rate_hz", f"must be > 0, got {self.rate_hz}")
        if self.initial_mode not in ("TELEOP", "POLICY", "HOLD"):
            raise ConfigError("initial_mode", f"expected TELEOP, POLICY or HOLD, got {self.initial_mode!r}")
        _positive(self.takeover_tau_max_nm, "takeover_tau_max_nm")
        if not 0.0 < self.takeover_authority < 1.0:
            raise ConfigError("takeover_authority", f"must lie in (0, 1), got {self.takeover_authority}")
        for i, v in enumerate(self.push_deadband_nm):
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"push_deadband_nm[{i}]", f"must be >= 0, got {v}")
        for key in ("push_filter_s", "gain_ramp_s", "push_accel_filter_s"):
            if not (math.isfinite(getattr(self, key)) and getattr(self, key) >= 0):
                raise ConfigError(key, f"must be >= 0, got {getattr(self, key)}")
        if not self.follower_timeout_s > 0:
            raise ConfigError("follower_timeout_s", f"must be > 0, got {self.follower_timeout_s}")
        if not (math.isfinite(self.policy_timeout_s) and self.policy_timeout_s >= 0):
            raise ConfigError("policy_timeout_s", f"must be >= 0 (0: no liveness check), got {self.policy_timeout_s}")


@dataclass(frozen=True)
class HandCommandConfig:
    """What reaches the BarrettHand."""

    max_velocity_rad_s: float | None = None  # None: the cell spec's hand.max_velocity_rad_s
    # A teleop-device command older than this is replaced by zero velocity; 0 disables the timeout
    # (the simulated operator sends commands only when they change).
    command_timeout_s: float = 0.0

    def validate(self) -> None:
        if self.max_velocity_rad_s is not None and not self.max_velocity_rad_s > 0:
            raise ConfigError("max_velocity_rad_s", f"must be > 0, got {self.max_velocity_rad_s}")
        if not self.command_timeout_s >= 0:
            raise ConfigError("command_timeout_s", f"must be >= 0, got {self.command_timeout_s}")


@dataclass(frozen=True)
class LoopConfig:
    """The real-time loop (the lockstep runner ignores everything but the period)."""

    rate_hz: float | None = None  # None: the cell spec's control_rate_hz
    spin_s: float = 0.0004  # busy-wait this long before each deadline instead of sleeping through it
    record_cycles: int = 60_000  # cycles kept in the timing record (2 min at 500 Hz)
    late_threshold_s: float = 0.002  # a cycle starting later than this after its deadline counts as late
    cpu: int | None = None  # pin the loop's thread to this CPU (Linux), None: leave it to the scheduler
    realtime_priority: int | None = None  # SCHED_FIFO priority for the loop thread, None: normal
    gc_control: bool = True  # the loop runs Python's garbage collector in its slack (loop.py), not Python

    def validate(self) -> None:
        if self.rate_hz is not None and not self.rate_hz > 0:
            raise ConfigError("rate_hz", f"must be > 0, got {self.rate_hz}")
        if not self.spin_s >= 0:
            raise ConfigError("spin_s", f"must be >= 0, got {self.spin_s}")
        if self.record_cycles < 1:
            raise ConfigError("record_cycles", f"must be >= 1, got {self.record_cycles}")
        if not self.late_threshold_s > 0:
            raise ConfigError("late_threshold_s", f"must be > 0, got {self.late_threshold_s}")


@dataclass(frozen=True)
class BridgeConfig:
    """Everything the bridge core needs besides the cell spec and the two arm models."""

    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    hold: HoldConfig = field(default_factory=HoldConfig)
    arbitration: ArbitrationConfig = field(default_factory=ArbitrationConfig)
    hand: HandCommandConfig = field(default_factory=HandCommandConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)


def default_config_path() -> Path:
    """The shipped default YAML (same values as the dataclass defaults)."""
    return Path(str(resources.files("tp_wam_bridge.control") / "bridge_default.yaml"))


def load_bridge_config(path: str | Path | None = None) -> BridgeConfig:
    """Load a BridgeConfig from YAML (None: the shipped default); every key is checked by config_io."""
    path = default_config_path() if path is None else Path(path)
    return from_dict(BridgeConfig, read_mapping(path), source=str(path))
