"""Joint references (PD setpoints) and the clamps every commanded setpoint passes through.

A `JointReference` is what the backend turns into torque: tau = tau_ff + kp (q_ref - q) + kd (dq_ref - dq)
(+ gravity), the ArmCommand contract of cell_io. Safety is enforced on the reference itself, so position-only
backends (Barrett's ROS 2 driver) get the same protection as torque backends:
- `clamp_for_torque`: q_ref limited so the PD torque at the measured state stays within a cap;
- `clamp_deviation`: q_ref within a max distance of the measured position;
- `clamp_to_limits`: q_ref inside the joint limits (applied last: it is the hard one).
`blend_references` mixes two PD laws so that the resulting torque is exactly the weighted sum of theirs, which
is how authority sharing and mode hand-overs stay torque-continuous.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.cell_io import ArmCommand


def clip(x, lo, hi):
    """np.clip without its per-call overhead (several us on 7-vectors, which adds up at 500 Hz)."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True)
class JointReference:
    """A PD law for one arm: references [rad, rad/s], gains [N m/rad, N m s/rad], feed-forward [N m]."""

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau_ff_nm: np.ndarray

    def to_command(self, gravity_comp: bool = True) -> ArmCommand:
        # Shares the arrays: references and commands are never modified in place (no copies at 500 Hz).
        return ArmCommand(
            tau_nm=self.tau_ff_nm,
            q_ref_rad=self.q_rad,
            dq_ref_rad_s=self.dq_rad_s,
            kp=self.kp,
            kd=self.kd,
            gravity_comp=gravity_comp,
        )

    def torque_at(self, q_rad: np.ndarray, dq_rad_s: np.ndarray) -> np.ndarray:
        """The torque this law asks for at a measured state (without gravity compensation) [N m]."""
        return self.tau_ff_nm + self.kp * (self.q_rad - q_rad) + self.kd * (self.dq_rad_s - dq_rad_s)

    def with_q(self, q_rad: np.ndarray) -> JointReference:
        return JointReference(q_rad, self.dq_rad_s, self.kp, self.kd, self.tau_ff_nm)


def reference(q_rad, dq_rad_s, kp, kd, tau_ff_nm=None) -> JointReference:
    """A JointReference that shares the given arrays (references are never modified in place)."""
    q = np.asarray(q_rad, dtype=np.float64)
    return JointReference(
        q,
        np.asarray(dq_rad_s, dtype=np.float64),
        np.asarray(kp, dtype=np.float64),
        np.asarray(kd, dtype=np.float64),
        np.zeros_like(q) if tau_ff_nm is None else np.asarray(tau_ff_nm, dtype=np.float64),
    )


def blend_references(weight_b: np.ndarray | float, a: JointReference, b: JointReference) -> JointReference:
    """(1 - w) a + w b as torques: gains blend linearly and references are gain-weighted, per joint.

    For every measured state, torque(blend) = (1 - w) torque(a) + w torque(b) exactly.
    """
    w = np.broadcast_to(np.asarray(weight_b, dtype=np.float64), a.q_rad.shape)
    # Exact at the ends: no rounding creeps into a reference that is not blended at all.
    if not np.any(w):
        return a
    if np.all(w == 1.0):
        return b
    kp = (1.0 - w) * a.kp + w * b.kp
    kd = (1.0 - w) * a.kd + w * b.kd
    q = np.where(w == 0.0, a.q_rad, _weighted(w, a.kp, a.q_rad, b.kp, b.q_rad, kp))
    dq = np.where(w == 0.0, a.dq_rad_s, _weighted(w, a.kd, a.dq_rad_s, b.kd, b.dq_rad_s, kd))
    tau = (1.0 - w) * a.tau_ff_nm + w * b.tau_ff_nm
    return JointReference(q, dq, kp, kd, tau)


def _weighted(w, ga, xa, gb, xb, g) -> np.ndarray:
    # Where both gains vanish the reference carries no torque: take the plain blend so it stays meaningful.
    num = (1.0 - w) * ga * xa + w * gb * xb
    plain = (1.0 - w) * xa + w * xb
    safe = np.where(g > 0, g, 1.0)
    return np.where(g > 0, num / safe, plain)


def clamp_for_torque(ref: JointReference, q_rad, dq_rad_s, tau_cap_nm) -> tuple[JointReference, np.ndarray]:
    """Limit q_ref so that |kp (q_ref - q) + kd (dq_ref - dq) + tau_ff| <= cap at the measured state.

    Joints with kp = 0 cannot be limited through q_ref; their feed-forward torque is clipped instead.
    Returns the reference and a mask of the joints that were clamped.
    """
    cap = tau_cap_nm
    rest = ref.kd * (ref.dq_rad_s - dq_rad_s)
    rest += ref.tau_ff_nm
    kp = ref.kp
    if float(kp.min()) > 0.0:
        # |kp (q_ref - q) + rest| <= cap  <=>  q_ref in q + [-cap - rest, cap - rest] / kp
        base = q_rad - rest / kp
        span = cap / kp
        q_ref = np.minimum(np.maximum(ref.q_rad, base - span), base + span)
        tau_ff = ref.tau_ff_nm
    else:
        has_kp = kp > 0
        safe_kp = np.where(has_kp, kp, 1.0)
        q_ref = np.where(has_kp, clip(ref.q_rad, q_rad + (-cap - rest) / safe_kp, q_rad + (cap - rest) / safe_kp),
                         ref.q_rad)
        tau_ff = np.where(has_kp, ref.tau_ff_nm, clip(ref.tau_ff_nm, -cap, cap))
    return JointReference(q_ref, ref.dq_rad_s, ref.kp, ref.kd, tau_ff), q_ref != ref.q_rad


def clamp_deviation(q_ref_rad, q_rad, max_deviation_rad) -> np.ndarray:
    """q_ref within +-max_deviation of the measured position."""
    q = np.asarray(q_rad, dtype=np.float64)
    return clip(q_ref_rad, q - max_deviation_rad, q + max_deviation_rad)


def clamp_to_limits(q_ref_rad, lower_rad, upper_rad, margin_rad: float = 0.0) -> np.ndarray:
    """q_ref inside [lower + margin, upper - margin]."""
    return clip(q_ref_rad, np.asarray(lower_rad) + margin_rad, np.asarray(upper_rad) - margin_rad)
