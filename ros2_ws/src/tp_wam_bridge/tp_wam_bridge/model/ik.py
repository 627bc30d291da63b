"""Inverse kinematics on an `ArmModel`: damped least squares with joint limits and a rest-posture null space.

Used by the scripted teleoperator to plan demos, and usable for anything that needs a joint configuration
for a tool pose. The target is a frame rigidly offset from the tool frame (`offset_m`, in the tool frame), for
example the hand's grasp point. Failure is a result with a reason, never an exception, so callers can skip
an unreachable target and say why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tp_wam_bridge.model.wam import ArmModel


@dataclass(frozen=True)
class IKResult:
    q_rad: np.ndarray
    success: bool
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    reason: str = ""


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def pose_error(arm: ArmModel, q: np.ndarray, target_pos: np.ndarray, target_rot: np.ndarray,
               offset_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """6-vector error [position; rotation (log map, base axes)] of the offset frame, and the frame's Jacobian."""
    pos, rot = arm.fk(q)
    point = pos + rot @ offset_m
    jac = arm.jacobian(q)
    lever = rot @ offset_m
    jac_point = jac.copy()
    jac_point[:3] = jac[:3] - _skew(lever) @ jac[3:]  # v_point = v_tool + w x lever
    err = np.concatenate([target_pos - point, pin.log3(target_rot @ rot.T)])
    return err, jac_point


def solve_ik(
    arm: ArmModel,
    target_pos: np.ndarray,
    target_rot: np.ndarray,
    q_seed: np.ndarray,
    offset_m: np.ndarray | None = None,
    q_rest: np.ndarray | None = None,
    limit_margin_rad: float = 0.05,
    position_tol_m: float = 1e-4,
    rotation_tol_rad: float = 1e-3,
    max_iterations: int = 200,
    damping: float = 0.02,
    rest_gain: float = 0.1,
    rotation_weight: float = 0.5,
) -> IKResult:
    """Joint angles that put the offset frame at (target_pos, target_rot), starting from q_seed.

    The solution stays `limit_margin_rad` inside the joint limits; redundancy (7 joints, 6 constraints) is
    resolved toward `q_rest` (default: the seed).
    """
    target_pos = np.asarray(target_pos, dtype=np.float64)
    target_rot = np.asarray(target_rot, dtype=np.float64)
    offset = np.zeros(3) if offset_m is None else np.asarray(offset_m, dtype=np.float64)
    lo, hi = arm.lower_rad + limit_margin_rad, arm.upper_rad - limit_margin_rad
    q = np.clip(np.asarray(q_seed, dtype=np.float64), lo, hi)
    rest = q.copy() if q_rest is None else np.asarray(q_rest, dtype=np.float64)
    if not (np.all(np.isfinite(target_pos)) and np.all(np.isfinite(target_rot)) and np.all(np.isfinite(q))):
        return IKResult(q, False, np.inf, np.inf, 0, "target or seed is not finite")
    weights = np.array([1.0, 1.0, 1.0, rotation_weight, rotation_weight, rotation_weight])
    eye_n = np.eye(arm.nq)
    for it in range(1, max_iterations + 1):
        err, jac = pose_error(arm, q, target_pos, target_rot, offset)
        pe, re = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        if pe <= position_tol_m and re <= rotation_tol_rad:
            return IKResult(q, True, pe, re, it)
        jw = jac * weights[:, None]
        ew = err * weights
        jjt = jw @ jw.T + (damping**2) * np.eye(6)
        dq = jw.T @ np.linalg.solve(jjt, ew)
        pinv = jw.T @ np.linalg.solve(jjt, jw)
        # The posture term is first-order only: fade it out near convergence so it cannot stall the solve.
        fade = min(1.0, (pe + re) / 0.01)
        dq += (eye_n - pinv) @ (fade * rest_gain * (rest - q))
        step = float(np.max(np.abs(dq)))
        if step > 0.3:
            dq *= 0.3 / step
        q = np.clip(q + dq, lo, hi)
    err, _ = pose_error(arm, q, target_pos, target_rot, offset)
    pe, re = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
    at_limit = [arm.joint_names[i] for i in np.flatnonzero((q <= lo + 1e-9) | (q >= hi - 1e-9))]
    why = f"no solution within {max_iterations} iterations: residual {pe * 1000:.1f} mm, {np.degrees(re):.1f} deg"
    if at_limit:
        why += f" with joints {at_limit} at their limits"
    ok = pe <= 10 * position_tol_m and re <= 10 * rotation_tol_rad
    return IKResult(q, ok, pe, re, max_iterations, "" if ok else why)


def orientation_ik(
    arm: ArmModel,
    target_rot: np.ndarray,
    q_fixed: np.ndarray,
    joints: slice,
    q_seed: np.ndarray | None = None,
    tol_rad: float = 1e-6,
    max_iterations: int = 100,
    damping: float = 1e-3,
) -> IKResult:
    """Angles of `joints` (the others held at q_fixed) that give the tool frame the rotation `target_rot`.

    Used to express a follower wrist orientation in the leader's wrist exoskeleton (any axes).
    """
    q = np.asarray(q_fixed if q_seed is None else q_seed, dtype=np.float64).copy()
    q_fixed = np.asarray(q_fixed, dtype=np.float64)
    idx = np.arange(arm.nq)[joints]
    q[np.setdiff1d(np.arange(arm.nq), idx)] = q_fixed[np.setdiff1d(np.arange(arm.nq), idx)]
    lo, hi = arm.lower_rad[idx], arm.upper_rad[idx]
    for it in range(1, max_iterations + 1):
        _, rot = arm.fk(q)
        err = pin.log3(target_rot @ rot.T)
        re = float(np.linalg.norm(err))
        if re <= tol_rad:
            return IKResult(q, True, 0.0, re, it)
        jac = arm.jacobian(q)[3:, idx]
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(3), err)
        q[idx] = np.clip(q[idx] + dq, lo, hi)
    _, rot = arm.fk(q)
    re = float(np.linalg.norm(pin.log3(target_rot @ rot.T)))
    ok = re <= 1e-3
    return IKResult(q, ok, 0.0, re, max_iterations,
                    "" if ok else f"wrist orientation unreachable: residual {np.degrees(re):.2f} deg")
