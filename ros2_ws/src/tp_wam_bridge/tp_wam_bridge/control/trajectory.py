"""Jerk-limited setpoint streams at the control rate (ruckig, online: one update per cycle).

Ruckig's free version neither enforces position limits nor plans through intermediate waypoints (that needs
its cloud service), so the callers feed one waypoint at a time as a moving target and clamp the result
themselves; `correct()` pushes a clamped setpoint back into the stream so the next cycle starts from what was
actually commanded.

Three uses: the chunk executor (reach the next chunk row at its time), the coupling's sync phase (approach the
moving leader as fast as the limits allow) and HOLD/ESTOP (brake to a stop, then hold).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, RuckigError, Synchronization

from tp_wam_bridge.control.setpoint import clip

TARGET_VELOCITY_MARGIN = 0.99  # target velocities are clipped to this fraction of the velocity limit


class TrajectoryError(RuntimeError):
    """Ruckig refused the input (non-finite state or target, or an impossible request)."""


@dataclass(frozen=True)
class Setpoint:
    """One cycle's reference: position [rad], velocity [rad/s], acceleration [rad/s^2]."""

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    ddq_rad_s2: np.ndarray


class JerkLimitedStream:
    """An online ruckig trajectory advanced one control period per `step` call.

    `reset` seeds it (the first setpoint is the seed itself); `retarget` aims at a target position/velocity,
    optionally no earlier than `min_duration_s` from now (to pass a chunk row at its time); `brake` aims at
    zero velocity, after which the reached position is held.
    """

    def __init__(self, dof: int, period_s: float, max_velocity, max_acceleration, max_jerk):
        self.dof = int(dof)
        self.period_s = float(period_s)
        self._otg = Ruckig(self.dof, self.period_s)
        self._inp = InputParameter(self.dof)
        self._out = OutputParameter(self.dof)
        self.set_limits(max_velocity, max_acceleration, max_jerk)
        self._inp.synchronization = Synchronization.Time
        self._q = np.zeros(self.dof)
        self._dq = np.zeros(self.dof)
        self._ddq = np.zeros(self.dof)
        self._stopped = False
        self._braking = False
        self._last_result = Result.Finished
        self.sync_fallbacks = 0  # plans made without time synchronization (see _update)

    def set_limits(self, max_velocity, max_acceleration, max_jerk) -> None:
        self._vmax = np.asarray(max_velocity, dtype=np.float64).reshape(self.dof)
        self._inp.max_velocity = self._vmax.tolist()
        self._inp.max_acceleration = np.asarray(max_acceleration, dtype=np.float64).reshape(self.dof).tolist()
        self._inp.max_jerk = np.asarray(max_jerk, dtype=np.float64).reshape(self.dof).tolist()

    @property
    def max_velocity(self) -> np.ndarray:
        return self._vmax

    def reset(self, q_rad, dq_rad_s=None, ddq_rad_s2=None) -> Setpoint:
        """Seed the stream at a state; returns it unchanged as this cycle's setpoint."""
        q = np.array(q_rad, dtype=np.float64).reshape(self.dof)
        dq = np.zeros(self.dof) if dq_rad_s is None else np.array(dq_rad_s, dtype=np.float64).reshape(self.dof)
        ddq = np.zeros(self.dof) if ddq_rad_s2 is None else np.array(ddq_rad_s2, dtype=np.float64).reshape(self.dof)
        if not (np.isfinite(q).all() and np.isfinite(dq).all() and np.isfinite(ddq).all()):
            raise TrajectoryError(f"cannot seed a trajectory at a non-finite state q={q}, dq={dq}")
        self._q, self._dq, self._ddq = q, dq, ddq
        self._stopped = False
        self._braking = False
        self._sync_input()
        return self.setpoint()

    def correct(self, q_rad, dq_rad_s=None) -> None:
        """Replace the stream's position (and velocity) by what was really commanded after clamping."""
        self._q = np.array(q_rad, dtype=np.float64).reshape(self.dof)
        if dq_rad_s is not None:
            self._dq = np.array(dq_rad_s, dtype=np.float64).reshape(self.dof)
        self._sync_input()

    def setpoint(self) -> Setpoint:
        return Setpoint(self._q.copy(), self._dq.copy(), self._ddq.copy())

    def retarget(self, target_q, target_dq=None, min_duration_s: float | None = None) -> None:
        """Aim at (target_q, target_dq), arriving no earlier than min_duration_s from now.

        Call it only when the target changes: every call makes ruckig plan anew, and re-planning each cycle
        with a shrinking minimum duration lets it jump between profile families near the target.
        """
        inp = self._inp
        tq = np.asarray(target_q, dtype=np.float64).reshape(self.dof)
        tdq = np.zeros(self.dof) if target_dq is None else np.asarray(target_dq, dtype=np.float64).reshape(self.dof)
        if not (np.isfinite(tq).all() and np.isfinite(tdq).all()):
            raise TrajectoryError(f"non-finite trajectory target {tq} / {tdq}")
        # A target velocity beyond the limit makes ruckig refuse the whole input, and one exactly at the limit
        # leaves it no margin (infeasible profiles from a state accelerating toward it): stay just inside.
        tdq = clip(tdq, -TARGET_VELOCITY_MARGIN * self._vmax, TARGET_VELOCITY_MARGIN * self._vmax)
        inp.control_interface = ControlInterface.Position
        inp.target_position = tq.tolist()
        inp.target_velocity = tdq.tolist()
        inp.target_acceleration = [0.0] * self.dof
        inp.minimum_duration = None if min_duration_s is None else max(float(min_duration_s), self.period_s)
        inp.synchronization = Synchronization.Time
        self._braking = False
        self._stopped = False

    def brake(self) -> None:
        """Aim at zero velocity (jerk-limited stop); once stopped, `step` holds the reached position."""
        if self._braking:
            return
        inp = self._inp
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = [0.0] * self.dof
        inp.target_acceleration = [0.0] * self.dof
        inp.minimum_duration = None
        inp.synchronization = Synchronization.Time
        self._braking = True
        self._stopped = False

    def step(self) -> Setpoint:
        """Advance one control period along the current plan."""
        if self._stopped:
            return self.setpoint()
        self._update()
        if self._braking and (self._last_result == Result.Finished or not np.any(self._dq)):
            self._stopped = True
            self._dq[:] = 0.0
            self._ddq[:] = 0.0
            self._sync_input()
        return self.setpoint()

    @property
    def stopped(self) -> bool:
        return self._stopped

    # ------------------------------------------------------------------------------------------ internals
    def _sync_input(self) -> None:
        inp = self._inp
        inp.current_position = self._q.tolist()
        # Ruckig brakes a current velocity beyond its limit, so the seed may exceed it.
        inp.current_velocity = self._dq.tolist()
        inp.current_acceleration = self._ddq.tolist()

    def _update(self) -> Setpoint:
        try:
            result = self._otg.update(self._inp, self._out)
        except (RuckigError, RuntimeError) as exc:  # RuckigError is not a RuntimeError
            if self._inp.synchronization == Synchronization.No:
                raise TrajectoryError(f"ruckig refused the input: {exc}") from None
            # Time synchronization has numerically infeasible corner cases (ruckig: "error in step 2 in dof ...
            # for t sync") while every joint's own time-optimal profile exists: plan so until the next target.
            self._inp.synchronization = Synchronization.No
            self.sync_fallbacks += 1
            try:
                result = self._otg.update(self._inp, self._out)
            except (RuckigError, RuntimeError):
                # Last resort before giving up: arrive at the target position at rest, as soon as possible.
                self._inp.minimum_duration = None
                if self._inp.control_interface == ControlInterface.Position:
                    self._inp.target_velocity = [0.0] * self.dof
                try:
                    result = self._otg.update(self._inp, self._out)
                except (RuckigError, RuntimeError) as exc3:
                    raise TrajectoryError(f"ruckig refused the input: {exc3}") from None
        self._last_result = result
        if result not in (Result.Working, Result.Finished):
            raise TrajectoryError(f"ruckig returned {result!r}")
        out = self._out
        self._q = np.array(out.new_position)
        self._dq = np.array(out.new_velocity)
        self._ddq = np.array(out.new_acceleration)
        out.pass_to_input(self._inp)
        return self.setpoint()
