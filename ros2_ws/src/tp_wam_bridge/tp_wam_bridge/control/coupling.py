"""Bilateral teleoperation coupling between the leader (4-DoF WAM + 3-DoF wrist exoskeleton) and the follower.

Follower side (TELEOP): J1-J4 PD toward the leader's J1-J4 (position-position coupling); J5-J7 PD toward the
wrist-orientation solution of `wrist.py`. When the coupling engages (start, re-link, mode change into TELEOP)
the follower does not jump to the leader: its reference blends from the last reference (braked jerk-limited)
to the moving leader target with a quintic weight over a time set by the gap (`sync_blend`), so it starts
where the follower was, moves no faster than the sync velocity plus the leader's own, and ends exactly on the
leader (a convergence test on a moving human-driven target would never be met).

Leader side (every mode but ESTOP, while linked): J1-J4 PD toward the follower's measured J1-J4 and an
orientation-error feedback torque on the exoskeleton, so the operator feels the follower (and, in POLICY, the
policy moving it). The leader's pull engages only once the arms are close, and then ramps in, so a leader far
from the follower is never yanked toward it. The same PD gives the operator's push: at the leader, the torque
the operator applies against the coupling is, quasi-statically, tau_h = kp_L (q_L - q_F) + kd_L (dq_L - dq_F).
The push is estimated from the law the leader was actually under (the previous cycle's command, evaluated at
the leader's measured state), not from the newest follower state: when the bridge's cycles come late (a busy
machine, a follower lagging its chunk) the leader only ever felt the older reference, and the difference
would read as a push although nobody touches the leader.

Link loss zeroes both coupling torques at once (the arbitration holds the follower).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tp_wam_bridge.cell_io import ArmCommand, ArmState
from tp_wam_bridge.control.config import TeleopConfig
from tp_wam_bridge.control.setpoint import JointReference, clamp_for_torque, clamp_to_limits, clip, reference
from tp_wam_bridge.control.trajectory import JerkLimitedStream
from tp_wam_bridge.control.wrist import WRIST, WristOrientationMap
from tp_wam_bridge.model import dynamics

ARM = slice(0, 4)


@dataclass(frozen=True)
class LeaderOutput:
    command: ArmCommand
    push_nm: np.ndarray  # estimated operator torque on leader J1-J4 [N m] (zeros when not engaged)
    engaged: bool
    scale: float  # leader coupling gain scale in [0, 1]
    wrist_error_rad: float  # orientation error between the follower's and the leader's wrist


class TeleopCoupling:
    IDLE, SYNC, COUPLED = "idle", "sync", "coupled"

    def __init__(self, config: TeleopConfig, follower_model, leader_model, period_s: float,
                 push_model_compensation: bool = True, push_accel_filter_s: float = 0.01):
        self.config = config
        self.leader_model = leader_model
        self.push_model_compensation = push_model_compensation
        self._accel_alpha = 1.0 if push_accel_filter_s <= 0 else 1.0 - math.exp(-period_s / push_accel_filter_s)
        self._leader_ddq = np.zeros(leader_model.nq)
        self._leader_prev: tuple[float, np.ndarray] | None = None
        self.period_s = float(period_s)
        self.wrist = WristOrientationMap(
            follower_model,
            leader_model,
            iterations=config.wrist_ik_iterations,
            singular_threshold=config.wrist_ik_singular_value,
            max_damping=config.wrist_ik_max_damping,
            max_step_rad=config.wrist_ik_max_step_rad,
        )
        self.lower = np.asarray(follower_model.lower_rad, dtype=np.float64)
        self.upper = np.asarray(follower_model.upper_rad, dtype=np.float64)
        self.follower_kp = np.asarray(config.follower_kp)
        self.follower_kd = np.asarray(config.follower_kd)
        self.follower_cap = np.asarray(config.follower_torque_cap_nm)
        self.leader_kp = np.asarray(config.leader_kp)
        self.leader_kd = np.asarray(config.leader_kd)
        self.leader_cap = np.asarray(config.leader_torque_cap_nm)
        self.wrist_cap = np.asarray(config.wrist_feedback_cap_nm)
        self._leader_caps = np.concatenate([self.leader_cap, self.wrist_cap])
        self.sync_velocity = np.asarray(config.sync_velocity_rad_s, dtype=np.float64)
        self._stream = JerkLimitedStream(7, period_s, np.full(7, 10.0), config.sync_max_acceleration_rad_s2,
                                         config.sync_max_jerk_rad_s3)
        self.phase = self.IDLE
        self._blend_t0 = 0.0
        self._blend_s: float | None = None  # blend duration, fixed at the first cycle after engage()
        self._wrist_w: np.ndarray | None = None  # warm start of the wrist solution
        self._target_t = np.nan
        self._target = (np.zeros(7), np.zeros(7))
        self.wrist_solution_error_rad = 0.0
        self._leader_engaged_t: float | None = None
        self._leader_ref: JointReference | None = None  # the law sent to the leader last cycle (None: gravity only)

    # ------------------------------------------------------------------------------------------ follower side
    def target(self, t_s: float, leader: ArmState, follower: ArmState) -> tuple[np.ndarray, np.ndarray]:
        """The follower configuration (q, dq) the leader asks for: its J1-J4 and the matching J5-J7.

        Computed at most once per cycle time (the coupling and the POLICY authority blend share it).
        """
        if t_s == self._target_t:
            return self._target
        warm = follower.q_rad[WRIST] if self._wrist_w is None else self._wrist_w
        sol = self.wrist.solve(leader.q_rad[WRIST], leader.dq_rad_s[WRIST], warm,
                               max_change_rad=self.config.wrist_max_velocity_rad_s * self.period_s)
        self._wrist_w = sol.q_rad
        self.wrist_solution_error_rad = sol.error_rad
        q = np.concatenate([leader.q_rad[ARM], sol.q_rad])
        dq = np.concatenate([leader.dq_rad_s[ARM], sol.dq_rad_s])
        q = clamp_to_limits(q, self.lower, self.upper)
        self._target_t = t_s
        self._target = (q, dq)
        return self._target

    def engage(self, seed_q_rad, seed_dq_rad_s) -> None:
        """Start blending from the follower's last reference to the leader (no setpoint jump)."""
        self._stream.reset(seed_q_rad, seed_dq_rad_s)
        self._stream.brake()
        self.phase = self.SYNC
        self._blend_s = None

    def disengage(self) -> None:
        self.phase = self.IDLE
        self._wrist_w = None

    def follower_reference(self, t_s: float, leader: ArmState, follower: ArmState) -> JointReference:
        """TELEOP reference for the follower (engages from the measured state if engage() was not called)."""
        target_q, target_dq = self.target(t_s, leader, follower)
        if self.phase == self.IDLE:
            self.engage(follower.q_rad, follower.dq_rad_s)
        if self.phase == self.SYNC:
            seed = self._stream.step()
            if self._blend_s is None:
                gap = np.max(np.abs(target_q - seed.q_rad) / self.sync_velocity)
                self._blend_s = max(self.config.sync_min_s, float(gap))
                self._blend_t0 = t_s
            w, dw = sync_blend((t_s - self._blend_t0) / self._blend_s)
            dw /= self._blend_s
            q = (1.0 - w) * seed.q_rad + w * target_q
            dq = (1.0 - w) * seed.dq_rad_s + w * target_dq + dw * (target_q - seed.q_rad)
            if w >= 1.0:
                self.phase = self.COUPLED
        else:
            q, dq = target_q, target_dq
        ref = reference(clamp_to_limits(q, self.lower, self.upper), dq, self.follower_kp, self.follower_kd)
        ref, _ = clamp_for_torque(ref, follower.q_rad, follower.dq_rad_s, self.follower_cap)
        return ref.with_q(clamp_to_limits(ref.q_rad, self.lower, self.upper))

    # ------------------------------------------------------------------------------------------ leader side
    def leader_output(self, t_s: float, leader: ArmState, follower: ArmState, active: bool) -> LeaderOutput:
        """The leader's command: pulled toward the follower while linked and active, else gravity only."""
        cfg = self.config
        self._track_leader_acceleration(t_s, leader)
        if not active:
            self._leader_engaged_t = None
            self._leader_ref = None
            return LeaderOutput(_gravity_only(leader), np.zeros(4), False, 0.0, 0.0)
        tau_w, wrist_err = self.wrist.leader_feedback(
            leader.q_rad[WRIST], leader.dq_rad_s[WRIST], follower.q_rad[WRIST], follower.dq_rad_s[WRIST],
            cfg.wrist_feedback_stiffness_nm_rad, cfg.wrist_feedback_damping_nms_rad)
        if self._leader_engaged_t is None:
            arm_gap = float(np.max(np.abs(leader.q_rad[ARM] - follower.q_rad[ARM])))
            if arm_gap < cfg.leader_engage_tolerance_rad and wrist_err < cfg.leader_engage_tolerance_rad:
                self._leader_engaged_t = t_s
            else:
                self._leader_ref = None
                return LeaderOutput(_gravity_only(leader), np.zeros(4), False, 0.0, wrist_err)
        scale = min(1.0, (t_s - self._leader_engaged_t) / cfg.leader_engage_ramp_s)
        n = leader.q_rad.shape[0]
        kp = np.zeros(n)
        kd = np.zeros(n)
        kp[ARM] = scale * self.leader_kp
        kd[ARM] = scale * self.leader_kd
        q_ref = leader.q_rad.copy()
        dq_ref = leader.dq_rad_s.copy()
        q_ref[ARM] = follower.q_rad[ARM]
        dq_ref[ARM] = follower.dq_rad_s[ARM]
        tau = np.zeros(n)
        tau[WRIST] = clip(scale * tau_w, -self.wrist_cap, self.wrist_cap)
        ref, _ = clamp_for_torque(JointReference(q_ref, dq_ref, kp, kd, tau), leader.q_rad, leader.dq_rad_s,
                                  self._leader_caps)
        push = self._operator_push(leader)  # against the law in force until now, before it is replaced
        self._leader_ref = ref
        return LeaderOutput(ref.to_command(), push, True, scale, wrist_err)

    # ------------------------------------------------------------------------------------------ operator push
    def _track_leader_acceleration(self, t_s: float, leader: ArmState) -> None:
        prev = self._leader_prev
        if prev is not None and t_s > prev[0]:
            raw = (leader.dq_rad_s - prev[1]) / (t_s - prev[0])
            self._leader_ddq += self._accel_alpha * (raw - self._leader_ddq)
        self._leader_prev = (t_s, leader.dq_rad_s.copy())

    def _operator_push(self, leader: ArmState) -> np.ndarray:
        """The operator's torque on leader J1-J4: what the coupling PD holds against, less the leader's own motion.

        Leader dynamics with gravity compensation: M ddq + C dq = tau_coupling + tau_h (- friction), so
        tau_h = M ddq + C dq - tau_coupling, with tau_coupling the torque of the law the leader has been under
        since the last cycle at its measured state: kp_L s (q_F' - q_L) + kd_L s (dq_F' - dq_L), where q_F' is
        the follower state that law was made from and s the engage ramp (zero before the first engaged cycle).
        Quasi-statically (follower still) this is kp_L (q_L - q_F) + kd_L (dq_L - dq_F): a real push reads as
        before; what a late cycle adds (the follower moved on, the leader never felt it) does not.
        """
        applied = self._leader_ref
        push = np.zeros(4) if applied is None else -applied.torque_at(leader.q_rad, leader.dq_rad_s)[ARM]
        if self.push_model_compensation:
            m = self.leader_model
            motion = dynamics.rnea(m.model, m.data, leader.q_rad, leader.dq_rad_s, self._leader_ddq)
            motion -= pin.computeGeneralizedGravity(m.model, m.data, leader.q_rad)
            push += motion[ARM]
        return push


def _gravity_only(arm: ArmState) -> ArmCommand:
    return ArmCommand(tau_nm=np.zeros_like(arm.q_rad), gravity_comp=True)


def sync_blend(x: float) -> tuple[float, float]:
    """Quintic smoothstep w(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1] and dw/dx (zero rate and curvature at the ends)."""
    if x >= 1.0:
        return 1.0, 0.0
    if x <= 0.0:
        return 0.0, 0.0
    return x**3 * (10.0 - 15.0 * x + 6.0 * x * x), 30.0 * x * x * (1.0 - x) ** 2
