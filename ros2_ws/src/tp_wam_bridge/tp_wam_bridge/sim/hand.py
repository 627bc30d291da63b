"""A simulated BarrettHand BH8-262 in its real-time velocity mode: spread + three fingers.

Joints (cell spec order): spread, f1, f2, f3 (the proximal joints; the distal joints follow mechanically and
are only drawn). A `HandCommandData` sets the spread velocity and the grasp velocity of all three fingers
(positive closes, tp_msgs/HandCommand); the joint velocities follow the command with a first-order lag and
stop at the joint ranges. When the scene reports an object between the fingers, the fingers stall at the
contact angle, as the real hand's fingers stall on an object.
"""

from __future__ import annotations

import math

import numpy as np

from tp_wam_bridge.cell_io import HandState
from tp_wam_bridge.msgs.convert import HandCommandData
from tp_wam_bridge.sim.arm import SimFault
from tp_wam_bridge.sim.config import HandSimConfig


class SimHand:
    N_JOINTS = 4  # spread, f1, f2, f3

    def __init__(self, config: HandSimConfig, max_velocity_rad_s: float):
        self.config = config
        self.max_velocity_rad_s = float(max_velocity_rad_s)
        self.lower = np.array([config.spread_range_rad[0]] + [config.finger_range_rad[0]] * 3)
        self.upper = np.array([config.spread_range_rad[1]] + [config.finger_range_rad[1]] * 3)
        self.reset()

    def reset(self) -> None:
        self.q = np.clip(np.array(self.config.initial_q_rad, dtype=np.float64), self.lower, self.upper)
        self.dq = np.zeros(self.N_JOINTS)
        self.command = HandCommandData(0.0, 0.0, 0.0)
        self._velocity = np.zeros(self.N_JOINTS)
        self.blocked_at_rad: float | None = None  # fingers stall here while an object is held
        self._last_input = None
        self._alpha_dt = None

    def set_command(self, command: HandCommandData) -> None:
        spread, grasp = float(command.spread_velocity_rad_s), float(command.grasp_velocity_rad_s)
        if (spread, grasp) == self._last_input:
            return  # the bridge repeats its applied command every cycle
        if not (math.isfinite(spread) and math.isfinite(grasp)):
            raise SimFault(f"hand command is not finite: spread {spread}, grasp {grasp}")
        self._last_input = (spread, grasp)
        v = self.max_velocity_rad_s
        self.command = HandCommandData(command.stamp_s, min(max(spread, -v), v), min(max(grasp, -v), v))
        c = self.command
        self._velocity = np.array([c.spread_velocity_rad_s] + [c.grasp_velocity_rad_s] * 3)

    def commanded_velocity(self) -> np.ndarray:
        return self._velocity

    def step(self, dt_s: float) -> None:
        if self._alpha_dt is None or self._alpha_dt[1] != dt_s:
            self._alpha_dt = (1.0 - np.exp(-dt_s / self.config.velocity_time_constant_s), dt_s)
        alpha = self._alpha_dt[0]
        self.dq = self.dq + alpha * (self.commanded_velocity() - self.dq)
        q = self.q + dt_s * self.dq
        upper = self.upper
        if self.blocked_at_rad is not None:
            upper = upper.copy()
            upper[1:] = np.minimum(upper[1:], self.blocked_at_rad)
        stopped = (q <= self.lower) | (q >= upper)
        self.q = np.minimum(np.maximum(q, self.lower), upper)
        if stopped.any():
            self.dq[stopped] = 0.0

    @property
    def finger_rad(self) -> float:
        """Mean proximal angle of the three fingers [rad] (0 open, 2.443 closed)."""
        q = self.q
        return (float(q[1]) + float(q[2]) + float(q[3])) / 3.0

    def state(self, stamp_s: float) -> HandState:
        return HandState(stamp_s=stamp_s, q_rad=self.q.copy(), dq_rad_s=self.dq.copy())
