"""Wrist orientation coupling: the exoskeleton's 3 joints -> follower J5-J7 by matching orientation.

The exoskeleton's axes differ from the WAM wrist's (`leader_model(wrist_axes=...)`), so joint angles cannot
be copied: the leader's wrist orientation is computed through its kinematic model and the follower's J5-J7 are
solved each cycle to reproduce it.

Orientation is matched relative to each arm's forearm, not in the world: the wrist rotation relative to the
forearm depends on the three wrist joints only, so transient J1-J4 tracking errors do not leak into the wrist
(and the solution is the same whatever the arms' J1-J4). Concretely, with R~_X(w) = R_X(0, 0, 0, 0, w) the tool
rotation of arm X with J1-J4 at zero, the follower solves
    R~_F(w_F) = C R~_L(w_L),   C = R~_F(0) R~_L(0)^T
(C aligns the two tool frames at zero wrist angles; the identity for the default models).

The WAM wrist is spherical with J5 and J7 parallel at zero (a z-y-z wrist, singular at J6 = 0). Written as a
product of exponentials about its zero-pose axes, R~_F(w) = S Rz(q5) Ry(q6) Rz(q7) S^T R~_F(0), the match is
solved in closed form (z-y-z Euler angles; `_zyz_candidates`), and of its two branches and 2 pi shifts the one
nearest the previous solution is taken (continuous). At and near J6 = 0 only q5 + q7 is determined; q5 stays
where it was, and a change that needs a fast J5/J7 swing is spread over cycles (`max_change_rad`) instead of
jumping. Damped least squares on the angular Jacobian (damping fading in below a singular-value threshold) maps
the leader's wrist angular velocity to J5-J7 rates and refines the solution when the wrist is not z-y-z.
The leader gets the orientation error between the follower's measured wrist and its own as feedback torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from tp_wam_bridge.control.setpoint import clip

WRIST = slice(4, 7)


@dataclass(frozen=True)
class WristSolution:
    q_rad: np.ndarray  # follower J5-J7
    dq_rad_s: np.ndarray  # follower J5-J7 velocity reproducing the leader's wrist angular velocity
    error_rad: float  # remaining orientation error after the iterations
    min_singular_value: float  # of the follower wrist Jacobian at the solution


def damped_pseudo_inverse(jac: np.ndarray, singular_threshold: float, max_damping: float) -> tuple[np.ndarray, float]:
    """Singularity-robust inverse of a square Jacobian (damping lambda^2 = (1 - (s/eps)^2) lambda_max^2 below eps).

    Returns (J^#, smallest singular value).
    """
    # V diag(s / (s^2 + lam^2)) U^T = (J^T J + lam^2 I)^-1 J^T: the same inverse from one symmetric eigenvalue
    # solve and one linear solve, cheaper than an SVD at 500 Hz.
    jtj = jac.T @ jac
    s_min = math.sqrt(max(float(np.linalg.eigvalsh(jtj)[0]), 0.0))
    if s_min < singular_threshold:
        jtj = jtj + (1.0 - (s_min / singular_threshold) ** 2) * max_damping**2 * np.eye(jac.shape[1])
    return np.linalg.solve(jtj, jac.T), s_min


class WristOrientationMap:
    """Maps the leader's exoskeleton angles to follower J5-J7 and computes the leader's wrist feedback."""

    def __init__(
        self,
        follower_model,
        leader_model,
        iterations: int = 3,
        singular_threshold: float = 0.15,
        max_damping: float = 0.08,
        max_step_rad: float = 0.3,
    ):
        if follower_model.nq != 7 or leader_model.nq != 7:
            raise ValueError(
                f"the wrist map needs a 7-joint follower and a 4 + 3 joint leader, got {follower_model.nq} and "
                f"{leader_model.nq}"
            )
        self.follower = follower_model
        self.leader = leader_model
        self.iterations = int(iterations)
        self.singular_threshold = float(singular_threshold)
        self.max_damping = float(max_damping)
        self.max_step_rad = float(max_step_rad)
        self._lower = np.asarray(follower_model.lower_rad)[WRIST]
        self._upper = np.asarray(follower_model.upper_rad)[WRIST]
        self._lo_list = [float(v) for v in self._lower]
        self._hi_list = [float(v) for v in self._upper]
        self._qf = np.zeros(7)
        self._ql = np.zeros(7)
        self._leader_key = b""
        self._leader_cache: tuple[np.ndarray, np.ndarray] = (np.eye(3), np.zeros((3, 3)))
        rf0, jf0 = self.follower_rotation(np.zeros(3))
        rl0, _ = self.leader_rotation(np.zeros(3))
        self.alignment = rf0 @ rl0.T  # C
        self._rf0 = rf0
        self._frame, self._q7_sign = _zyz_frame(jf0)
        self.closed_form = self._frame is not None and self._closed_form_matches()

    # ------------------------------------------------------------------------------------------ kinematics
    @staticmethod
    def _rotation_and_jacobian(arm, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # One pinocchio pass gives both (ArmModel.fk + .jacobian would run forward kinematics twice).
        jac = pin.computeFrameJacobian(arm.model, arm.data, q, arm.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)
        rot = pin.updateFramePlacement(arm.model, arm.data, arm.tool_frame_id).rotation
        return rot.copy(), jac[3:6, WRIST].copy()

    def follower_rotation(self, w_rad) -> tuple[np.ndarray, np.ndarray]:
        """R~_F(w) and the (3, 3) angular Jacobian of J5-J7 there (base axes)."""
        self._qf[WRIST] = w_rad
        return self._rotation_and_jacobian(self.follower, self._qf)

    def leader_rotation(self, w_rad) -> tuple[np.ndarray, np.ndarray]:
        """R~_L(w) and the (3, 3) angular Jacobian of the exoskeleton joints there (base axes).

        Cached for the last angles: the solution and the feedback of one cycle ask for the same ones.
        """
        key = np.asarray(w_rad, dtype=np.float64).tobytes()
        if key != self._leader_key:
            self._ql[WRIST] = w_rad
            self._leader_cache = self._rotation_and_jacobian(self.leader, self._ql)
            self._leader_key = key
        return self._leader_cache

    # ------------------------------------------------------------------------------------------ coupling
    def solve(self, leader_w_rad, leader_dw_rad_s, follower_w_init_rad, max_change_rad: float | None = None
              ) -> WristSolution:
        """Follower J5-J7 matching the leader's wrist orientation, continuous from follower_w_init_rad.

        max_change_rad bounds how far the solution may move from the warm start in one call: near the
        singularity an orientation change can need a fast J5/J7 swing, which is then spread over cycles.
        """
        rl, jl = self.leader_rotation(leader_w_rad)
        target = self.alignment @ rl
        w0 = clip(np.array(follower_w_init_rad, dtype=np.float64), self._lower, self._upper)
        lo, hi = self._lower, self._upper
        if max_change_rad is not None:
            lo = np.maximum(lo, w0 - max_change_rad)
            hi = np.minimum(hi, w0 + max_change_rad)
        if self.closed_form:
            w = clip(self._closed_form(target, w0), lo, hi)
            rf, jf = self.follower_rotation(w)
        else:
            w = w0
            rf, jf = self.follower_rotation(w)
            for _ in range(self.iterations):
                err = pin.log3(target @ rf.T)
                jinv, _ = damped_pseudo_inverse(jf, self.singular_threshold, self.max_damping)
                step = clip(jinv @ err, -self.max_step_rad, self.max_step_rad)
                w = clip(w + step, lo, hi)
                rf, jf = self.follower_rotation(w)
        err = pin.log3(target @ rf.T)
        jinv, s_min = damped_pseudo_inverse(jf, self.singular_threshold, self.max_damping)
        omega_target = self.alignment @ (jl @ np.asarray(leader_dw_rad_s, dtype=np.float64))
        return WristSolution(w, jinv @ omega_target, float(np.linalg.norm(err)), s_min)

    def _closed_form(self, target: np.ndarray, w_prev: np.ndarray) -> np.ndarray:
        m = self._frame.T @ target @ self._rf0.T @ self._frame
        sign7 = self._q7_sign
        p5, p6, p7 = (float(v) for v in w_prev)
        best, best_cost = None, math.inf
        for c5, c6, c7 in _zyz_candidates(m, p5, p7 * sign7):
            cand = (_nearest_turn(c5, p5), c6, _nearest_turn(c7 * sign7, p7))
            # Prefer solutions inside the limits, then the nearest to the previous one.
            outside = sum(max(lo - c, 0.0) + max(c - hi, 0.0) for c, lo, hi in zip(cand, self._lo_list, self._hi_list))
            cost = 1e3 * outside + (cand[0] - p5) ** 2 + (cand[1] - p6) ** 2 + (cand[2] - p7) ** 2
            if cost < best_cost:
                best, best_cost = cand, cost
        return np.array(best)

    def _closed_form_matches(self) -> bool:
        rng = np.random.default_rng(0)
        for _ in range(5):
            w = rng.uniform(-1.0, 1.0, 3)
            rot, _ = self.follower_rotation(w)
            sol = self._closed_form(rot, w + 0.01)
            back, _ = self.follower_rotation(sol)
            if np.linalg.norm(pin.log3(back @ rot.T)) > 1e-8:
                return False
        return True

    def leader_feedback(self, leader_w_rad, leader_dw_rad_s, follower_w_rad, follower_dw_rad_s,
                        stiffness_nm_rad: float, damping_nms_rad: float) -> tuple[np.ndarray, float]:
        """Exoskeleton torque pulling the operator's wrist toward the follower's measured orientation.

        tau = J~_L^T (k e + d (C^T w_F - w_L)), e = log(C^T R~_F R~_L^T) in the leader's arm-zero base frame.
        Returns (tau (3,) [N m], orientation error [rad]).
        """
        rl, jl = self.leader_rotation(leader_w_rad)
        rf, jf = self.follower_rotation(follower_w_rad)
        err = pin.log3(self.alignment.T @ rf @ rl.T)
        omega_f = self.alignment.T @ (jf @ np.asarray(follower_dw_rad_s, dtype=np.float64))
        omega_l = jl @ np.asarray(leader_dw_rad_s, dtype=np.float64)
        wrench = stiffness_nm_rad * err + damping_nms_rad * (omega_f - omega_l)
        return jl.T @ wrench, float(np.linalg.norm(err))


def _zyz_frame(jac_zero: np.ndarray) -> tuple[np.ndarray | None, float]:
    """Frame S = [y x z, y, z] with z along J5 and y along J6 at zero, if the wrist is z-y-z (else None)."""
    a5, a6, a7 = (jac_zero[:, i] / np.linalg.norm(jac_zero[:, i]) for i in range(3))
    parallel = float(a5 @ a7)
    if abs(abs(parallel) - 1.0) > 1e-9 or abs(float(a5 @ a6)) > 1e-9:
        return None, 1.0
    return np.column_stack([np.cross(a6, a5), a6, a5]), float(np.sign(parallel))


def _zyz_candidates(m: np.ndarray, q5_prev: float, q7_prev: float, singular_sin: float = 1e-9):
    """z-y-z Euler angles (q5, q6, q7) with Rz(q5) Ry(q6) Rz(q7) = m: both branches, or the singular family."""
    m02, m12, m22 = float(m[0, 2]), float(m[1, 2]), float(m[2, 2])
    s6 = math.hypot(m02, m12)
    q6 = math.atan2(s6, m22)
    if s6 < singular_sin:
        # J5 and J7 aligned: only their sum (q6 = 0) or difference (q6 = pi) is fixed; keep q5.
        if m22 > 0:
            total = math.atan2(float(m[1, 0]), float(m[0, 0]))
            return [(q5_prev, 0.0, total - q5_prev)]
        diff = math.atan2(float(m[1, 0]), -float(m[0, 0]))
        return [(q5_prev, math.pi, q5_prev - diff), (q5_prev, -math.pi, q5_prev - diff)]
    q5 = math.atan2(m12, m02)
    q7 = math.atan2(float(m[2, 1]), -float(m[2, 0]))
    return [(q5, q6, q7), (q5 + math.pi, -q6, q7 + math.pi)]


def _nearest_turn(angle: float, reference: float) -> float:
    """angle + 2 pi k closest to reference."""
    return angle + 2.0 * math.pi * round((reference - angle) / (2.0 * math.pi))
