"""Chunk execution: the newest valid ActionChunk -> 500 Hz follower setpoints (POLICY mode).

Row i of a chunk is meant for stamp + (i - first_future_index + 1) * step_period (ChunkData), the stamp being
the observation time. Every cycle the executor aims a jerk-limited stream (ruckig) at the next row still in the
future, to arrive at that row's time with the chunk's own velocity there (a Catmull-Rom tangent through the
neighbouring rows), so the rows are passed at their times without stopping. A late chunk therefore starts at
the row that is due next: the rows already in the past are dropped. When the stream is activated it is seeded
with the measured state, so the first POLICY setpoint is the measured position.

Every setpoint is clamped (in this order) to the torque cap at the measured state, to +-max_deviation around
the measured position and to the joint limits (minus a margin); a clamp is fed back into the stream. Past the
last row the stream settles on it.

The tracking law (`tracking_torque`): the soft PD at the lab's policy gains around the stream's setpoint, plus a
feed-forward torque that makes the setpoint what the arm does rather than where it lags behind: friction
(Coulomb, smoothed through the reference velocity, and viscous), the inertia of the reference motion
(M(q) ddq_ref + C(q, dq_ref) dq_ref of the follower model; gravity compensation is the backend's) and a bounded
integral of the position error for what no model holds (static friction, a grasped object's weight). The
stiffness an operator or an obstacle feels is still kp: the feed-forward does not depend on the measured error
and the integral is bounded and held back (`_integrate`) whenever the arm does not follow for a reason the
policy should not fight: it may only unwind toward zero (never grow) on a clamped setpoint (torque cap, deviation
clip, joint-limit margin), where the operator shares the arm (the bridge passes `integrate=False` per joint),
while the measured position is outside the limit margin, and while the error is beyond `integral_band_rad`
(something holds the arm). It is reset on activate / deactivate (every mode change:
takeover, HOLD, ESTOP) and on every rejected chunk.

Validation (`check_structure` without a clock, `check_timing` with one) rejects, with a reason that names the
problem: wrong or reordered arm columns, unknown columns, shapes that do not add up, non-finite values,
targets beyond the joint limits by more than a tolerance (smaller excursions are clamped), chunks older than
the timeout, chunks from the future, chunks with no row left in the future, and chunks older than the one in
use. Hand columns (bhand_spread_vel, bhand_grasp_vel) go to the hand, interpolated at the current time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from tp_wam_bridge.cell_spec import HAND_COMMAND_COLUMNS
from tp_wam_bridge.control.config import ExecutorConfig
from tp_wam_bridge.control.setpoint import (
    JointReference,
    clamp_deviation,
    clamp_for_torque,
    clamp_to_limits,
    clip,
    reference,
)
from tp_wam_bridge.control.trajectory import JerkLimitedStream
from tp_wam_bridge.model import dynamics
from tp_wam_bridge.msgs.convert import ChunkData


class ChunkRejected(ValueError):
    """A chunk the executor will not play; `kind` is a short category for counting."""

    def __init__(self, kind: str, reason: str):
        self.kind = kind
        self.reason = reason
        super().__init__(f"chunk rejected ({kind}): {reason}")


@dataclass(frozen=True)
class PreparedChunk:
    """A structurally valid chunk split into arm rows and hand rows, with absolute row times."""

    chunk: ChunkData
    row_times_s: np.ndarray  # (H,)
    arm_rows: np.ndarray  # (H, n_arm), clamped into the limits
    arm_tangents: np.ndarray  # (H, n_arm) Catmull-Rom velocities at each row [rad/s]
    hand_rows: np.ndarray | None  # (H, 2) spread / grasp velocity [rad/s], None without hand columns
    clamped_values: int  # arm values moved into the limits (within the tolerance)

    @property
    def end_of_execute_s(self) -> float:
        """Time of the last row the policy asked to execute."""
        c = self.chunk
        return float(self.row_times_s[c.first_future_index + c.execute_steps - 1])


@dataclass(frozen=True)
class ExecutorStatus:
    active: bool
    sequence: int  # of the chunk in use (-1: none)
    target_row: int  # row the stream aims at (-1: none)
    time_left_s: float  # until the last execute row of the chunk in use (nan: none)
    chunk_age_s: float  # now - stamp of the chunk in use (nan: none)
    dropped_rows: int  # rows already in the past when the chunk in use was adopted
    clamp_cycles: int  # cycles in which a setpoint was clamped (since start)


@dataclass
class _Counters:
    accepted: int = 0
    rejected: int = 0
    rejected_by_kind: dict = field(default_factory=dict)
    last_reject_reason: str = ""


class ChunkExecutor:
    def __init__(self, config: ExecutorConfig, joint_names, lower_rad, upper_rad, period_s: float,
                 hand_max_velocity_rad_s: float, model=None):
        """model: the follower's ArmModel, for the inertia feed-forward (needed when config.inertia_feedforward)."""
        self.config = config
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        self.lower = np.asarray(lower_rad, dtype=np.float64)
        self.upper = np.asarray(upper_rad, dtype=np.float64)
        self.period_s = float(period_s)
        self.hand_max = float(hand_max_velocity_rad_s)
        self.kp = np.asarray(config.kp, dtype=np.float64)
        self.kd = np.asarray(config.kd, dtype=np.float64)
        self.cap = np.asarray(config.torque_cap_nm, dtype=np.float64)
        self.ki = np.asarray(config.ki, dtype=np.float64)
        self.integral_limit = np.asarray(config.integral_limit_nm, dtype=np.float64)
        self.coulomb = np.asarray(config.friction_coulomb_nm, dtype=np.float64)
        self.viscous = np.asarray(config.friction_viscous_nm_s, dtype=np.float64)
        self._band = np.asarray(config.integral_band_rad, dtype=np.float64)
        self._ff_cap = config.feedforward_cap_fraction * self.cap
        self._inv_band = 1.0 / config.friction_velocity_band_rad_s
        self._ki_dt = self.ki * self.period_s
        self._has_integral = bool(np.any(self.ki > 0))
        self._inside_mid = 0.5 * (self.lower + self.upper)
        self._inside_half = 0.5 * (self.upper - self.lower) - config.limit_margin_rad
        self._inertia = None
        if config.inertia_feedforward:
            if model is None:
                raise ValueError("executor.inertia_feedforward needs the follower model (ChunkExecutor(model=...))")
            self._inertia = _InertiaTorque(model)
        self.integral_nm = np.zeros(self.n)  # the integral torque (replaced, never modified in place)
        self._seen_rejections = 0
        self.stream = JerkLimitedStream(self.n, period_s, config.max_velocity_rad_s, config.max_acceleration_rad_s2,
                                        config.max_jerk_rad_s3)
        self.current: PreparedChunk | None = None
        self.active = False
        self.counters = _Counters()
        self._target_row = -1
        self._dropped_rows = 0
        self._clamp_cycles = 0
        self._last_t = math.nan

    # ------------------------------------------------------------------------------------------ validation
    def check_structure(self, chunk: ChunkData) -> PreparedChunk:
        """Everything that can be checked without a clock; raises ChunkRejected."""
        cfg = self.config
        names = tuple(chunk.joint_names)
        pos = np.asarray(chunk.positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != len(names):
            raise ChunkRejected("malformed", f"positions have shape {pos.shape}, expected (H, {len(names)}) for "
                                             f"joint names {list(names)}")
        h = pos.shape[0]
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ChunkRejected("malformed", f"duplicate columns {dup}")
        unknown = [n for n in names if n not in self.joint_names and n not in HAND_COMMAND_COLUMNS]
        if unknown:
            raise ChunkRejected("malformed", f"unknown columns {unknown} (arm joints {list(self.joint_names)}, "
                                             f"hand columns {list(HAND_COMMAND_COLUMNS)})")
        arm_cols = [i for i, n in enumerate(names) if n in self.joint_names]
        arm_names = tuple(names[i] for i in arm_cols)
        if set(arm_names) != set(self.joint_names):
            missing = [n for n in self.joint_names if n not in arm_names]
            raise ChunkRejected("malformed", f"arm joints {missing} missing (dof {len(names)})")
        if arm_names != self.joint_names:
            raise ChunkRejected("joint_order", f"arm columns in order {list(arm_names)}, expected "
                                               f"{list(self.joint_names)}")
        hand_cols = [names.index(c) for c in HAND_COMMAND_COLUMNS if c in names]
        if hand_cols and len(hand_cols) != len(HAND_COMMAND_COLUMNS):
            raise ChunkRejected("malformed", f"hand columns must be all of {list(HAND_COMMAND_COLUMNS)} or none")
        ffi, k = int(chunk.first_future_index), int(chunk.execute_steps)
        if not 0 <= ffi < h:
            raise ChunkRejected("too_short", f"first_future_index {ffi} outside horizon {h}")
        if k < 1 or ffi + k > h:
            raise ChunkRejected("too_short", f"execute_steps {k} does not fit horizon {h} after row {ffi}")
        if not (math.isfinite(chunk.step_period_s) and chunk.step_period_s > 0):
            raise ChunkRejected("malformed", f"step_period_s {chunk.step_period_s} must be finite and > 0")
        if not math.isfinite(chunk.stamp_s):
            raise ChunkRejected("malformed", f"stamp {chunk.stamp_s} is not finite")
        if not np.isfinite(pos).all():
            bad = np.argwhere(~np.isfinite(pos))[0]
            raise ChunkRejected("non_finite", f"row {bad[0]} column {names[bad[1]]!r} is {pos[bad[0], bad[1]]}")
        arm = pos[:, arm_cols]
        tol = cfg.limit_tolerance_rad
        below = arm < self.lower - tol
        above = arm > self.upper + tol
        if np.any(below | above):
            r, j = np.argwhere(below | above)[0]
            lim = self.lower[j] if below[r, j] else self.upper[j]
            raise ChunkRejected("out_of_limits", f"row {r} {self.joint_names[j]} = {arm[r, j]:.3f} rad beyond its "
                                                 f"limit {lim:.3f} rad by more than {tol:.3f} rad")
        lo = self.lower + cfg.limit_margin_rad
        hi = self.upper - cfg.limit_margin_rad
        arm_clamped = clip(arm, lo, hi)
        clamped = int(np.count_nonzero(arm_clamped != arm))
        times = chunk.row_times_s()
        hand = None
        if hand_cols:
            hand = clip(pos[:, hand_cols], -self.hand_max, self.hand_max)
        return PreparedChunk(chunk, times, arm_clamped, _tangents(arm_clamped, times), hand, clamped)

    def check_timing(self, prepared: PreparedChunk, t_s: float) -> None:
        """The clock-dependent checks at the time the chunk would be adopted; raises ChunkRejected."""
        cfg = self.config
        c = prepared.chunk
        age = t_s - c.stamp_s
        if age > cfg.chunk_timeout_s:
            raise ChunkRejected("stale", f"age {age:.3f} s > {cfg.chunk_timeout_s:.3f} s (sequence {c.sequence})")
        if age < -cfg.future_tolerance_s:
            raise ChunkRejected("from_future", f"stamped {-age:.3f} s in the future (clock skew?)")
        future = int(np.count_nonzero(prepared.row_times_s[c.first_future_index:] > t_s))
        if future < cfg.min_future_rows:
            raise ChunkRejected("too_short", f"only {future} rows left in the future at arrival "
                                             f"(age {age:.3f} s, horizon {c.horizon})")
        cur = self.current
        if cur is not None and c.stamp_s <= cur.chunk.stamp_s:
            raise ChunkRejected("out_of_order", f"stamp {c.stamp_s:.3f} not newer than the chunk in use "
                                                f"({cur.chunk.stamp_s:.3f}, sequence {cur.chunk.sequence})")

    def reject(self, exc: ChunkRejected) -> None:
        """Count a rejection; the integral is dropped at the next step (this may run on another thread)."""
        cnt = self.counters
        cnt.rejected += 1
        cnt.rejected_by_kind[exc.kind] = cnt.rejected_by_kind.get(exc.kind, 0) + 1
        cnt.last_reject_reason = str(exc)

    def offer(self, prepared: PreparedChunk, t_s: float) -> None:
        """Adopt a structurally valid chunk if its timing is right; raises ChunkRejected (already counted)."""
        try:
            self.check_timing(prepared, t_s)
        except ChunkRejected as exc:
            self.reject(exc)
            raise
        self.current = prepared
        self.counters.accepted += 1
        ffi = prepared.chunk.first_future_index
        self._dropped_rows = int(np.count_nonzero(prepared.row_times_s[ffi:] <= t_s))
        self._target_row = -1  # re-aim on the next step

    # ------------------------------------------------------------------------------------------ execution
    def activate(self, t_s: float, q_rad, dq_rad_s) -> JointReference:
        """Seed at the measured state; this cycle's setpoint IS the measured state (position and velocity).

        A measured velocity beyond the limit is kept: ruckig brakes it down within the acceleration limits.
        """
        sp = self.stream.reset(np.asarray(q_rad, dtype=np.float64), np.asarray(dq_rad_s, dtype=np.float64))
        self.active = True
        self._target_row = -1
        self._last_t = t_s
        self.reset_integral()
        return reference(np.asarray(q_rad, dtype=np.float64).copy(), sp.dq_rad_s, self.kp, self.kd)

    def deactivate(self) -> None:
        self.active = False
        self._target_row = -1
        self.reset_integral()

    def reset_integral(self) -> None:
        self.integral_nm = np.zeros(self.n)

    def step(self, t_s: float, q_rad: np.ndarray, dq_rad_s: np.ndarray,
             integrate: bool | np.ndarray = True) -> JointReference:
        """The setpoint for the cycle that starts at t_s (activate() first).

        integrate: False (or False per joint) lets the integral only unwind this cycle (the bridge: on the joints
        the operator shares, and while the gains ramp in after a mode change).
        """
        if not self.active:
            raise RuntimeError("ChunkExecutor.step() before activate()")
        rejected = self.counters.rejected
        dropped = rejected != self._seen_rejections
        if dropped:  # a rejected chunk leaves no integral behind (none in this cycle's command either)
            self._seen_rejections = rejected
            self.reset_integral()
        if self.current is None:
            self.stream.brake()
        else:
            self._aim(t_s)
        sp = self.stream.step()
        self._last_t = t_s
        tau_ff = self.tracking_torque(q_rad, sp.dq_rad_s, sp.ddq_rad_s2)
        ref = reference(sp.q_rad, sp.dq_rad_s, self.kp, self.kd, tau_ff)
        ref, torque_clamped = clamp_for_torque(ref, q_rad, dq_rad_s, self.cap)
        q = clamp_deviation(ref.q_rad, q_rad, self.config.max_deviation_rad)
        q = clamp_to_limits(q, self.lower, self.upper, self.config.limit_margin_rad)
        followed = q == sp.q_rad
        if not followed.all():
            self._clamp_cycles += 1
            self.stream.correct(q)
            self._target_row = -1  # re-plan from the corrected state next cycle
        if self.current is not None and not dropped:
            self._integrate(sp.q_rad - q_rad, q_rad, followed & integrate)
        return ref.with_q(q)

    def tracking_torque(self, q_rad: np.ndarray, dq_ref_rad_s: np.ndarray, ddq_ref_rad_s2: np.ndarray) -> np.ndarray:
        """The feed-forward of the tracking law [N m]: friction + inertia of the reference motion + the integral,
        within feedforward_cap_fraction of the cap (the PD keeps the rest for feedback).

        Coulomb friction enters as tau_c tanh(dq_ref / band): a smoothed sign, so the feed-forward does not
        chatter around a reversal."""
        tau = self.coulomb * np.tanh(dq_ref_rad_s * self._inv_band)
        tau += self.viscous * dq_ref_rad_s
        if self._inertia is not None:
            tau += self._inertia(q_rad, dq_ref_rad_s, ddq_ref_rad_s2)
        tau += self.integral_nm
        return clip(tau, -self._ff_cap, self._ff_cap)

    def _integrate(self, error_rad: np.ndarray, q_rad: np.ndarray, allowed: np.ndarray) -> None:
        """Conditional integration (anti-windup), per joint: it grows only where `allowed` (the setpoint went out
        unclamped and the caller does not hold it), the arm is inside the limit margin and the error within the
        band; elsewhere it may only unwind (move toward zero, never past it)."""
        if not self._has_integral:
            return
        step = self._ki_dt * error_rad
        grow = np.abs(error_rad) < self._band
        grow &= np.abs(q_rad - self._inside_mid) <= self._inside_half  # inside the limit margin
        grow &= allowed
        i = self.integral_nm
        if grow.all():  # the usual cycle
            self.integral_nm = clip(i + step, -self.integral_limit, self.integral_limit)
            return
        unwind = ~grow & (step * i < 0.0)
        if grow.any() or unwind.any():
            new = clip(i + np.where(grow | unwind, step, 0.0), -self.integral_limit, self.integral_limit)
            # An unwinding joint stops at zero rather than winding up the other way.
            self.integral_nm = np.where(unwind & (new * i < 0.0), 0.0, new)

    def _aim(self, t_s: float) -> None:
        p = self.current
        times = p.row_times_s
        ffi = p.chunk.first_future_index
        # The next row due at least half a cycle from now.
        ahead = np.flatnonzero(times[ffi:] > t_s + 0.5 * self.period_s)
        if ahead.size == 0:
            row = p.chunk.horizon - 1
            if row != self._target_row:
                self.stream.retarget(p.arm_rows[row], np.zeros(self.n))
                self._target_row = row
            return
        row = ffi + int(ahead[0])
        if row != self._target_row:
            # The stream stands at the previous cycle (t_s - period): arrive at the row's time exactly.
            self.stream.retarget(p.arm_rows[row], p.arm_tangents[row], times[row] - (t_s - self.period_s))
            self._target_row = row

    def hand_command(self, t_s: float) -> np.ndarray | None:
        """Spread / grasp velocity at t_s from the chunk in use (linear between rows), None without hand columns."""
        p = self.current
        if p is None or p.hand_rows is None:
            return None
        times = p.row_times_s
        return np.array([np.interp(t_s, times, p.hand_rows[:, i]) for i in range(p.hand_rows.shape[1])])

    def status(self, t_s: float) -> ExecutorStatus:
        p = self.current
        if p is None:
            return ExecutorStatus(self.active, -1, -1, math.nan, math.nan, 0, self._clamp_cycles)
        return ExecutorStatus(self.active, int(p.chunk.sequence), self._target_row, p.end_of_execute_s - t_s,
                              t_s - p.chunk.stamp_s, self._dropped_rows, self._clamp_cycles)

    def forget(self) -> None:
        """Drop the chunk in use (POLICY was requested anew: a chunk planned while another source drove the arm
        assumed an arm that did not follow it)."""
        self.current = None
        self._target_row = -1

    def time_left_s(self, t_s: float) -> float:
        """Until the last executed row of the chunk in use (negative once past it; nan: none)."""
        return math.nan if self.current is None else self.current.end_of_execute_s - t_s

    def chunk_age_s(self, t_s: float) -> float:
        """now - stamp of the newest valid chunk; -1 when none was accepted."""
        return -1.0 if self.current is None else t_s - self.current.chunk.stamp_s


def _tangents(rows: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Catmull-Rom tangents: central differences inside, one-sided at the ends (the lab interpolates so)."""
    h = rows.shape[0]
    tan = np.zeros_like(rows)
    if h < 2:
        return tan
    tan[1:-1] = (rows[2:] - rows[:-2]) / (times[2:] - times[:-2])[:, None]
    tan[0] = (rows[1] - rows[0]) / (times[1] - times[0])
    tan[-1] = (rows[-1] - rows[-2]) / (times[-1] - times[-2])
    return tan


class _InertiaTorque:
    """M(q) ddq + C(q, dq) dq of an arm model, armature included (RNEA on a gravity-free copy of the model)."""

    def __init__(self, arm_model):
        self._model = arm_model.model.copy()
        # pinocchio 2 keeps the armature as a Python attribute of the model object, which copy() drops
        self._model.armature = np.array(arm_model.model.armature, dtype=np.float64)
        self._model.gravity.linear = np.zeros(3)
        self._data = self._model.createData()

    def __call__(self, q_rad, dq_rad_s, ddq_rad_s2) -> np.ndarray:
        """The torque [N m]."""
        return dynamics.rnea(self._model, self._data, q_rad, dq_rad_s, ddq_rad_s2)
