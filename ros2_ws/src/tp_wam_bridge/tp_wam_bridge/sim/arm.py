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
import pinocchio as pin

from tp_wam_bridge.cell_io import ArmCommand, ArmState
from tp_wam_bridge.model import dynamics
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
        self._refresh, self._h = 0, None
        self._zeros = np.zeros(self.arm.nq)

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
        arm = self.arm
        commanded = self._commanded(command)
        saturated = np.abs(commanded) > arm.torque_limit_nm
        tau = self._limited(commanded, command.gravity_comp)
        if command.gravity_comp:
            saturated |= np.abs(commanded.clip(-arm.torque_limit_nm, arm.torque_limit_nm)
                                + pin.computeGeneralizedGravity(arm.model, arm.data, self.q)) > arm.motor_limit_nm
        return AppliedTorque(motor_nm=tau, saturated=saturated)

    def _commanded(self, command: ArmCommand) -> np.ndarray:
        """tau_nm + kp (q_ref - q) + kd (dq_ref - dq), before any limit (a few numpy calls: the 500 Hz path)."""
        arm = self.arm
        tau = self._zeros if command.tau_nm is None else self._vector(command.tau_nm, "tau_nm")
        if command.q_ref_rad is not None:
            q_ref = np.minimum(np.maximum(self._vector(command.q_ref_rad, "q_ref_rad"), arm.lower_rad), arm.upper_rad)
            kp = arm.stock_kp if command.kp is None else self._vector(command.kp, "kp")
            tau = tau + kp * (q_ref - self.q)
        if command.q_ref_rad is not None or command.dq_ref_rad_s is not None:
            # Without q_ref, dq_ref alone damps toward a velocity (kd only).
            kd = arm.stock_kd if command.kd is None else self._vector(command.kd, "kd")
            dq_err = -self.dq if command.dq_ref_rad_s is None else self._vector(command.dq_ref_rad_s,
                                                                                "dq_ref_rad_s") - self.dq
            tau = tau + kd * dq_err
        if not np.isfinite(tau).all():
            self._diagnose(command)
        return tau

    def _limited(self, commanded: np.ndarray, gravity_comp: bool) -> np.ndarray:
        arm = self.arm
        tau = np.minimum(np.maximum(commanded, -arm.torque_limit_nm), arm.torque_limit_nm)
        if gravity_comp:
            tau = tau + pin.computeGeneralizedGravity(arm.model, arm.data, self.q)
        return np.minimum(np.maximum(tau, -arm.motor_limit_nm), arm.motor_limit_nm)

    def _vector(self, values, label: str) -> np.ndarray:
        arr = np.asarray(values, dtype=np.float64)
        if arr.shape != (self.arm.nq,):
            raise SimFault(f"{self.arm.name} command {label} has shape {arr.shape}, expected ({self.arm.nq},)")
        return arr

    def _diagnose(self, command: ArmCommand) -> None:
        """Name the non-finite part of a command (only called once the torque came out non-finite)."""
        for label in ("tau_nm", "q_ref_rad", "dq_ref_rad_s", "kp", "kd"):
            values = getattr(command, label)
            if values is not None:
                _check_finite(f"{self.arm.name} command {label}", np.asarray(values, dtype=np.float64),
                              self.arm.joint_names)
        raise SimFault(f"{self.arm.name} commanded torque is not finite")

    # -------------------------------------------------------------------- integration
    INERTIA_REFRESH_STEPS = 10  # the diagonal of M changes slowly: refresh it every few substeps

    def step(self, command: ArmCommand, dt_s: float, external_tau_nm: np.ndarray | None = None) -> np.ndarray:
        """Advance one control cycle of `dt_s` under `command` (+ an external joint torque, not limited).

        Returns the motor torque applied over the cycle [N m].
        """
        motor = self._limited(self._commanded(command), command.gravity_comp)
        tau = motor
        if external_tau_nm is not None:
            ext = self._vector(external_tau_nm, "external torque")
            tau = tau + ext
            if not np.isfinite(tau).all():
                _check_finite(f"{self.arm.name} external torque", ext, self.arm.joint_names)
        self.tau = motor
        h = dt_s / self.substeps
        model, data = self.arm.model, self.arm.data
        lo, hi = self.arm.lower_rad, self.arm.upper_rad
        q, dq = self.q, self.dq
        for _ in range(self.substeps):
            if self._refresh <= 0 or h != self._h:
                # Implicit viscous damping and Coulomb friction use the joint's effective inertia, the
                # diagonal of M (armature included).
                inertia = np.diagonal(dynamics.mass_matrix(model, data, q)).copy()
                self._damp = 1.0 / (1.0 + h * self.viscous_damping_nm_s / inertia)
                self._friction_dv = h * self.coulomb_friction_nm / inertia
                self._refresh, self._h = self.INERTIA_REFRESH_STEPS, h
            self._refresh -= 1
            dq = (dq + h * dynamics.aba(model, data, q, dq, tau)) * self._damp
            # Coulomb friction as a velocity decrement that cannot reverse a joint:
            # sign(dq) max(|dq| - dv, 0), written with fewer array operations.
            dq = dq - np.minimum(np.maximum(dq, -self._friction_dv), self._friction_dv)
            q = q + h * dq
            if ((q < lo) | (q > hi)).any():
                q, dq = self._stops(q, dq)
        self.q, self.dq = q, dq
        fastest = np.abs(dq).max()
        if not fastest <= self.velocity_fault_rad_s:  # also true for NaN
            if not (np.isfinite(q).all() and np.isfinite(dq).all()):
                raise SimFault(f"{self.arm.name} state became non-finite (q {q.tolist()}, dq {dq.tolist()})")
            joints = [self.arm.joint_names[i] for i in np.flatnonzero(np.abs(dq) > self.velocity_fault_rad_s)]
            raise SimFault(f"{self.arm.name} diverged: joints {joints} exceed {self.velocity_fault_rad_s} rad/s "
                           f"(dq {np.round(dq, 2).tolist()})")
        return motor

    def _stops(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inelastic joint stops: clamp the position, remove the outward velocity."""
        lo, hi = self.arm.lower_rad, self.arm.upper_rad
        below, above = q < lo, q > hi
        q = np.minimum(np.maximum(q, lo), hi)
        dq = dq.copy()
        dq[below] = np.maximum(dq[below], 0.0)
        dq[above] = np.minimum(dq[above], 0.0)
        return q, dq
