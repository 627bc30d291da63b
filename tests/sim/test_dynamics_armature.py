"""The WAM models' dynamics carry the motors' armature whatever pinocchio release runs them (model/dynamics.py)."""

from __future__ import annotations

import numpy as np

from tp_wam_bridge.model import dynamics
from tp_wam_bridge.model.wam import follower_model, leader_model

Q = np.array([0.1, 0.8, -0.3, 1.9, 0.2, 0.3, 0.1])
DQ = np.array([0.5, 0.3, -0.8, 0.4, 0.1, 0.1, 0.1])
DDQ = np.array([2.0, 1.0, -3.0, 1.0, 5.0, 3.0, 2.0])


def test_the_armature_is_in_the_mass_matrix_rnea_and_aba():
    for arm in (follower_model(with_hand=True), leader_model()):
        m, d = arm.model, arm.data
        assert np.all(m.armature > 0)
        zero = m.copy()
        zero.armature = np.zeros(m.nv)
        zd = zero.createData()
        # M with armature = M of the same links without it + diag(armature), on any pinocchio
        np.testing.assert_allclose(dynamics.mass_matrix(m, d, Q),
                                   dynamics.mass_matrix(zero, zd, Q) + np.diag(m.armature), atol=1e-12)
        M = dynamics.mass_matrix(m, d, Q)
        tau = dynamics.rnea(m, d, Q, DQ, DDQ)
        np.testing.assert_allclose(tau - dynamics.rnea(m, d, Q, DQ, np.zeros(m.nv)), M @ DDQ, atol=1e-9)
        # ABA inverts RNEA (the same M, armature included)
        np.testing.assert_allclose(dynamics.aba(m, d, Q, DQ, tau), DDQ, atol=1e-8)
        np.testing.assert_allclose(arm.forward_dynamics(Q, DQ, tau), DDQ, atol=1e-8)
        np.testing.assert_allclose(arm.mass_matrix(Q), M, atol=1e-12)
