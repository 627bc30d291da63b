"""Rigid-body dynamics of the WAM models with the motors' armature, whatever pinocchio release is installed.

The WAM's reflected motor inertia (wam_facts.md) is `model.armature`. pinocchio 3 and later add it to the mass
matrix in RNEA, CRBA and ABA; pinocchio 2 ignores it there (measured: 2.7.0, the newest on PyPI beside ROS's
numpy 1.26, gave a mass matrix without it and an ABA 2-4 x off on the wrist). A simulated cell, a bridge and
a push estimate on pinocchio 2 were then different machines from the same code: demos recorded in the ROS venv
trained a policy that placed 2/30 (29/30 from the other venv's demos), and the bridge's push estimate, missing
armature x acceleration on the leader, took the arm from the policy over ROS. Every dynamics call of the project
goes through these three functions, which add the armature themselves where pinocchio does not.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

# Whether this pinocchio's RNEA / CRBA / ABA include model.armature (3.0 and later).
ARMATURE_BUILT_IN = int(pin.__version__.split(".")[0]) >= 3


def rnea(model, data, q, dq, ddq) -> np.ndarray:
    """M(q) ddq + C(q, dq) dq + g(q), armature included [N m] (a new array)."""
    tau = pin.rnea(model, data, q, dq, ddq).copy()
    if not ARMATURE_BUILT_IN:
        tau += model.armature * ddq
    return tau


def mass_matrix(model, data, q) -> np.ndarray:
    """The full (symmetric) joint-space inertia M(q), armature on the diagonal [kg m^2]."""
    m = pin.crba(model, data, q)
    m = np.triu(m) + np.triu(m, 1).T  # crba fills the upper triangle only
    if not ARMATURE_BUILT_IN:
        m[np.diag_indices_from(m)] += model.armature
    return m


def aba(model, data, q, dq, tau) -> np.ndarray:
    """ddq = M(q)^-1 (tau - C(q, dq) dq - g(q)), armature included [rad/s^2] (a new array)."""
    if ARMATURE_BUILT_IN:
        return pin.aba(model, data, q, dq, tau).copy()
    return np.linalg.solve(mass_matrix(model, data, q), tau - pin.nonLinearEffects(model, data, q, dq))
