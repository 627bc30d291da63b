"""Shared control in POLICY: the operator's push on the leader lowers the policy's authority (the lab's law).

Per joint J1-J4 (wam_facts.md, lab human/policy arbitration):
    a_j = 1 / (1 + exp(6 |tau_h,j| / tau_max,j - 3)),   tau_max = (7, 5, 3, 2) N m,
where tau_h is the operator's torque on the leader (estimated by the coupling, low-pass filtered here, less a
dead band for the leader's unmodelled friction). The
follower gets a_j of the policy's PD torque and (1 - a_j) of the teleop coupling's, so pushing harder hands the
joint over continuously; once any joint's authority drops below the takeover threshold the arbitration gives
the arm to the operator (TELEOP).

With no push the raw law gives a_j = 1 / (1 + e^-3) = 0.953, i.e. the stiff teleop gains would still own ~20 %
of the follower's stiffness while nobody touches the leader. By default (`normalized`) the law is divided by
that value, so an untouched leader leaves the policy full authority (a = 1) and the shape and the takeover
threshold keep their meaning; `normalized=False` applies the lab's law as written.
"""

from __future__ import annotations

import math

import numpy as np

AUTHORITY_AT_REST = 1.0 / (1.0 + math.exp(-3.0))


def authority(push_nm: np.ndarray, tau_max_nm: np.ndarray, normalized: bool = True) -> np.ndarray:
    """The lab's sigmoid authority law a = 1 / (1 + exp(6 |tau_h| / tau_max - 3)), per joint.

    normalized: divided by its value at tau_h = 0, so that a = 1 without a push.
    """
    x = 6.0 * np.abs(push_nm) / tau_max_nm - 3.0
    a = 1.0 / (1.0 + np.exp(np.minimum(x, 50.0)))
    return np.minimum(a / AUTHORITY_AT_REST, 1.0) if normalized else a


def push_at_authority(a: float, tau_max_nm: np.ndarray, normalized: bool = True) -> np.ndarray:
    """|tau_h| at which the law gives authority a (the takeover threshold in N m, per joint)."""
    raw = a * AUTHORITY_AT_REST if normalized else a
    return np.maximum(tau_max_nm * (3.0 + math.log((1.0 - raw) / raw)) / 6.0, 0.0)


class TakeoverEstimator:
    """Low-pass filtered operator push -> per-joint authority and the takeover measure in [0, 1]."""

    def __init__(self, tau_max_nm, takeover_authority: float, filter_s: float, period_s: float,
                 normalized: bool = True, deadband_nm=None):
        self.tau_max_nm = np.asarray(tau_max_nm, dtype=np.float64)
        self.takeover_authority = float(takeover_authority)
        self.normalized = bool(normalized)
        self.deadband_nm = (np.zeros_like(self.tau_max_nm) if deadband_nm is None
                            else np.asarray(deadband_nm, dtype=np.float64))
        # The threshold is on the raw (filtered) push: dead band + the law's inverse at the takeover authority.
        self.threshold_nm = self.deadband_nm + push_at_authority(self.takeover_authority, self.tau_max_nm,
                                                                 self.normalized)
        self._alpha = 1.0 if filter_s <= 0 else 1.0 - math.exp(-period_s / filter_s)
        self.push_nm = np.zeros_like(self.tau_max_nm)
        self.authority = authority(self.push_nm, self.tau_max_nm, self.normalized)

    def reset(self) -> None:
        self.push_nm[:] = 0.0
        self.authority = authority(self.push_nm, self.tau_max_nm, self.normalized)

    def update(self, push_nm: np.ndarray) -> np.ndarray:
        self.push_nm += self._alpha * (np.asarray(push_nm, dtype=np.float64) - self.push_nm)
        effective = np.maximum(np.abs(self.push_nm) - self.deadband_nm, 0.0)
        self.authority = authority(effective, self.tau_max_nm, self.normalized)
        return self.authority

    @property
    def min_authority(self) -> float:
        return float(np.min(self.authority))

    @property
    def takeover(self) -> float:
        """0 = no push, 1 = at the takeover threshold (clipped)."""
        return float(min(1.0, np.max(np.abs(self.push_nm) / self.threshold_nm)))

    @property
    def taken_over(self) -> bool:
        return self.min_authority < self.takeover_authority

    def describe(self) -> str:
        j = int(np.argmin(self.authority))
        return (f"operator takeover: J{j + 1} authority {self.authority[j]:.2f} < {self.takeover_authority:.2f} "
                f"(push {abs(self.push_nm[j]):.2f} N m)")
