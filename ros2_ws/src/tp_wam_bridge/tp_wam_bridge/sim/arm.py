"""Rigid-body dynamics of one simulated WAM at the 500 Hz control rate.

Each control cycle the arm receives an `ArmCommand` (the control law of cell_io: feed-forward torque + joint
PD + gravity compensation) and an optional external torque (the operator's hand on the leader). The law is
evaluated once per control cycle and held for the cycle (zero-order hold, as a real 500 Hz loop does);
the motion is integrated with `substeps` semi-implicit Euler steps of pinocchio's ABA (armature included).
Viscous damping and Coulomb friction are applied implicitly (they can only slow a joint down, never
reverse it), so they stay stable at any step size. Joint stops are inelastic: a joint that reaches its
stop stays there with its outward velocity removed.

A non-finite command, state or a diverging velocity raises `SimFault` instead of propagating NaNs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.cell_io import ArmCommand, ArmState
from tp_wam_bridge.model.wam import ArmModel


class SimFault(RuntimeError):
    """The simulation cannot go on: a non-finite command or state, or a diverging arm."""


@dataclass(frozen=True)
class AppliedTorque:
    """What the motors applied in one cycle, for the state's `tau_nm` and for tests."""

    motor_nm: np.ndarray  # after the torque limits
    saturated: np.ndarray  # bool per joint


def _check_finite(label: str, values: np.ndarray | None, names: tuple[str, ...]) -> None:
    if values is None:
        return
    bad = ~np.isfinite(values)
    if bad.any():
        joints = [names[i] for i in np.flatnonzero(bad)]
        raise SimFault(f"{label} is not finite for joints {joints}: {values.tolist()}")


class ArmDynamics:
    """State (q, dq) of one arm and its integration under an `ArmCommand`."""

    def __init__(
        self,
        arm: ArmModel,
        q0_rad: np.ndarray,
        viscous_damping_nm_s: np.ndarray,
        coulomb_friction_nm: np.ndarray,
        substeps: int = 1,
        velocity_fault_rad_s: float = 50.0,
    ):
        self.arm = arm
        self.viscous_damping_nm_s = np.asarray(viscous_damping_nm_s, dtype=np.float64)
        self.coulomb_friction_nm = np.asarray(coulomb_friction_nm, dtype=np.float64)
        if self.viscous_damping_nm_s.shape != (arm.nq,) or self.coulomb_friction_nm.shape != (arm.nq,):
            raise ValueError(f"{arm.name}: damping and friction need {arm.nq} values each")
        if substeps < 1:
            raise ValueError(f"{arm.name}: substeps must be >= 1, got {substeps}")
        self.substeps = int(substeps)
        self.velocity_fault_rad_s = float(velocity_fault_rad_s)
        self.reset(q0_rad)

    def reset(self, q0_rad: np.ndarray) -> None:
        q0 = np.asarray(q0_rad, dtype=np.float64)
        if q0.shape != (self.arm.nq,):
            raise ValueError(f"{self.arm.name}: initial q has shape {q0.shape}, expected ({self.arm.nq},)")
        _check_finite(f"{self.arm.name} initial q", q0, self.arm.joint_names)
        self.q = self.arm.clamp(q0)
        self.dq = np.zeros(self.arm.nq)
        self.tau = self.arm.gravity(self.q)

    def state(self, stamp_s: float) -> ArmState:
        return ArmState(stamp_s=stamp_s, q_rad=self.q.copy(), dq_rad_s=self.dq.copy(), tau_nm=self.tau.copy())

    # -------------------------------------------------------------------- control law
    def motor_torque(self, command: ArmCommand) -> AppliedTorque:
        """The cell_io control law at the current state, within the torque limits.

        tau = clip(tau_nm + kp (q_ref - q) + kd (dq_ref - dq), torque_limit) + g(q) [if gravity_comp], then
        clipped to the motors' peak torque. As in libbarrett, the caps bound the controller's output and
        gravity compensation comes on top (the caps alone cannot hold the arm up). A q_ref outside the joint
        limits is clamped into them first (a target beyond a stop is never followed).
        """
        arm, names = self.arm, self.arm.joint_names
        who = arm.name
        tau = np.zeros(arm.nq)
        if command.tau_nm is not None:
            ff = self._vector(command.tau_nm, f"{who} command tau_nm")
            tau += ff
        if command.q_ref_rad is not None:
            q_ref = arm.clamp(self._vector(command.q_ref_rad, f"{who} command q_ref_rad"))
            kp = arm.stock_kp if command.kp is None else self._vector(command.kp, f"{who} command kp")
            kd = arm.stock_kd if command.kd is None else self._vector(command.kd, f"{who} command kd")
            dq_ref = (np.zeros(arm.nq) if command.dq_ref_rad_s is None
                      else self._vector(command.dq_ref_rad_s, f"{who} command dq_ref_rad_s"))
            tau += kp * (q_ref - self.q) + kd * (dq_ref - self.dq)
        elif command.dq_ref_rad_s is not None:
            # Velocity damping toward dq_ref without a position target (kd only).
            kd = arm.stock_kd if command.kd is None else self._vector(command.kd, f"{who} command kd")
            tau += kd * (self._vector(command.dq_ref_rad_s, f"{who} command dq_ref_rad_s") - self.dq)
        _check_finite(f"{who} commanded torque", tau, names)
        limit = arm.torque_limit_nm
        saturated = np.abs(tau) > limit
        tau = np.clip(tau, -limit, limit)
        if command.gravity_comp:
            tau += arm.gravity(self.q)
        peak = arm.motor_limit_nm
        saturated |= np.abs(tau) > peak
        return AppliedTorque(motor_nm=np.clip(tau, -peak, peak), saturated=saturated)

    def _vector(self, values, label: str) -> np.ndarray:
        arr = np.asarray(values, dtype=np.float64)
        if arr.shape != (self.arm.nq,):
            raise SimFault(f"{label} has shape {arr.shape}, expected ({self.arm.nq},)")
        _check_finite(label, arr, self.arm.joint_names)
        return arr

    # -------------------------------------------------------------------- integration
    def step(self, command: ArmCommand, dt_s: float, external_tau_nm: np.ndarray | None = None) -> AppliedTorque:
        """Advance one control cycle of `dt_s` under `command` (+ an external joint torque, not limited)."""
        applied = self.motor_torque(command)
        tau = applied.motor_nm
        if external_tau_nm is not None:
            ext = self._vector(external_tau_nm, f"{self.arm.name} external torque")
            tau = tau + ext
        self.tau = applied.motor_nm
        h = dt_s / self.substeps
        arm = self.arm
        for _ in range(self.substeps):
            ddq = arm.forward_dynamics(self.q, self.dq, tau)
            dq = self.dq + h * ddq
            dq = self._dissipate(dq, h)
            q = self.q + h * dq
            q, dq = self._stops(q, dq)
            self.q, self.dq = q, dq
        if not (np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.dq))):
            raise SimFault(f"{arm.name} state became non-finite (q {self.q.tolist()}, dq {self.dq.tolist()})")
        fast = np.abs(self.dq) > self.velocity_fault_rad_s
        if fast.any():
            joints = [arm.joint_names[i] for i in np.flatnonzero(fast)]
            raise SimFault(f"{arm.name} diverged: joints {joints} exceed {self.velocity_fault_rad_s} rad/s "
                           f"(dq {np.round(self.dq, 2).tolist()})")
        return applied

    def _dissipate(self, dq: np.ndarray, h: float) -> np.ndarray:
        """Implicit viscous damping, then Coulomb friction as a velocity decrement that cannot reverse a joint."""
        # Effective joint inertia: the diagonal of M (CRBA costs a few us, cheap enough for every substep).
        inertia = np.diag(self.arm.mass_matrix(self.q))
        dq = dq / (1.0 + h * self.viscous_damping_nm_s / inertia)
        decrement = h * self.coulomb_friction_nm / inertia
        return np.sign(dq) * np.maximum(np.abs(dq) - decrement, 0.0)

    def _stops(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.arm.lower_rad, self.arm.upper_rad
        below, above = q < lo, q > hi
        if below.any() or above.any():
            q = np.clip(q, lo, hi)
            dq = dq.copy()
            dq[below] = np.maximum(dq[below], 0.0)
            dq[above] = np.minimum(dq[above], 0.0)
        return q, dq
