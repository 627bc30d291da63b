"""Dynamic transport cost and straightness of a generated sample's integration trajectory (paper Sec. IV-B).

For a trajectory x_0 .. x_N (N = NFE) of chunks (H, D), each chunk step h is mapped to an end-effector pose
(p, R) by a forward-kinematics callable fk(q) -> (p (3,), R (3, 3)) of the joint columns, and
    J = sum_h sum_k ( ||p_{k+1} - p_k|| + r * theta(R_k, R_{k+1}) )                       (Eq. 7)
    straightness = J / sum_h ( ||p_N - p_0|| + r * theta(R_0, R_N) )                         (Eq. 8)
with r = 0.1 m and theta the geodesic angle between rotations. The same path length and ratio are reported in
normalized joint space (Euclidean norm of each chunk step). The library only takes the callable; tools pass
the WAM model's fk.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

ForwardKinematics = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
CHARACTERISTIC_LENGTH_M = 0.1


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Geodesic distance theta(Ra, Rb) = arccos((trace(Ra^T Rb) - 1) / 2) [rad]; batched over leading axes."""
    cos = (np.einsum("...ji,...ji->...", Ra, Rb) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


def poses_of(trajectory_q: np.ndarray, fk: ForwardKinematics) -> tuple[np.ndarray, np.ndarray]:
    """(K, H, J) joint configurations -> positions (K, H, 3) and rotations (K, H, 3, 3)."""
    k, h = trajectory_q.shape[:2]
    ps = np.empty((k, h, 3))
    rs = np.empty((k, h, 3, 3))
    for i in range(k):
        for j in range(h):
            p, r = fk(trajectory_q[i, j])
            ps[i, j], rs[i, j] = np.asarray(p).reshape(3), np.asarray(r).reshape(3, 3)
    return ps, rs


def pose_transport_cost(
    trajectory_q: np.ndarray, fk: ForwardKinematics, r: float = CHARACTERISTIC_LENGTH_M
) -> tuple[float, float]:
    """Eq. 7 and Eq. 8 over an integration trajectory of joint chunks (K = N + 1, H, J): (J, straightness)."""
    q = np.asarray(trajectory_q, dtype=np.float64)
    if q.ndim != 3 or q.shape[0] < 2:
        raise ValueError(f"trajectory must be (N + 1 >= 2, H, J), got {q.shape}")
    p, R = poses_of(q, fk)
    step = np.linalg.norm(np.diff(p, axis=0), axis=-1) + r * rotation_angle(R[:-1], R[1:])
    cost = float(step.sum())
    chord = float((np.linalg.norm(p[-1] - p[0], axis=-1) + r * rotation_angle(R[0], R[-1])).sum())
    return cost, _ratio(cost, chord)


def joint_transport_cost(trajectory: np.ndarray) -> tuple[float, float]:
    """Path length of a trajectory (K, H, D) summed over chunk steps, and its straightness (any space)."""
    x = np.asarray(trajectory, dtype=np.float64)
    if x.ndim != 3 or x.shape[0] < 2:
        raise ValueError(f"trajectory must be (N + 1 >= 2, H, D), got {x.shape}")
    cost = float(np.linalg.norm(np.diff(x, axis=0), axis=-1).sum())
    chord = float(np.linalg.norm(x[-1] - x[0], axis=-1).sum())
    return cost, _ratio(cost, chord)


def _ratio(cost: float, chord: float) -> float:
    if chord <= 1e-12:
        return 1.0 if cost <= 1e-12 else float("inf")
    return cost / chord


def summarize(values: Sequence[float]) -> dict:
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=np.float64)
    if v.size == 0:
        return {"mean": None, "median": None, "count": 0}
    return {"mean": float(v.mean()), "median": float(np.median(v)), "std": float(v.std()), "count": int(v.size)}
