"""WAM models built from the wam_facts.md tables: kinematics, dynamics, limits, URDF export."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tp_wam_bridge.model.urdf import arm_to_urdf
from tp_wam_bridge.model.wam import WAM_ARMATURE, follower_model, leader_model

CHECK_Q = np.array([0.0, -1.7, 0.0, 2.97, 0.0, 0.0, 0.0])
CHECK_GRAVITY = np.array([0.0, 18.42, 0.06, -4.47, -0.06, -0.13, 0.0])  # wam_facts.md, without the hand


def _random_q(arm, rng):
    return rng.uniform(arm.lower_rad, arm.upper_rad)


def _rot(axis, angle):
    return pin.exp3(np.asarray(axis, dtype=float) * angle)


@pytest.mark.parametrize("with_hand", [True, False])
def test_tool_plate_at_zero(with_hand):
    pos, rot = follower_model(with_hand=with_hand).fk(np.zeros(7))
    np.testing.assert_allclose(pos, [0.0, 0.0, 0.9109], atol=1e-9)
    np.testing.assert_allclose(rot, np.eye(3), atol=1e-12)


def test_gravity_check_value_within_one_percent():
    g = follower_model(with_hand=False).gravity(CHECK_Q)
    big = np.abs(CHECK_GRAVITY) > 1.0
    np.testing.assert_allclose(g[big], CHECK_GRAVITY[big], rtol=0.01)
    # The small entries are given to 2 decimals in the table.
    np.testing.assert_allclose(g[~big], CHECK_GRAVITY[~big], atol=0.006)


def test_hand_mass_loads_the_shoulder_and_wrist():
    bare, hand = follower_model(with_hand=False), follower_model(with_hand=True)
    extra = hand.gravity(CHECK_Q) - bare.gravity(CHECK_Q)
    # 1.2 kg hanging in front of the shoulder: J2 and J4 carry more load, J1 (vertical axis) none.
    assert extra[1] > 1.0 and abs(extra[3]) > 1.0 and abs(extra[0]) < 1e-9
    assert hand.mass_matrix(CHECK_Q)[6, 6] > bare.mass_matrix(CHECK_Q)[6, 6]


def test_joint_names_match_cell_spec(sim_spec):
    assert follower_model().joint_names == sim_spec.follower.joints
    assert leader_model().joint_names == sim_spec.leader.joints


@pytest.mark.parametrize("make", [follower_model, leader_model])
def test_jacobian_matches_finite_differences(make):
    arm = make()
    rng = np.random.default_rng(1)
    for _ in range(3):
        q = _random_q(arm, rng)
        jac = arm.jacobian(q)
        assert jac.shape == (6, arm.nq)
        p0, r0 = arm.fk(q)
        eps = 1e-6
        for j in range(arm.nq):
            dq = np.zeros(arm.nq)
            dq[j] = eps
            p1, r1 = arm.fk(q + dq)
            np.testing.assert_allclose((p1 - p0) / eps, jac[:3, j], atol=1e-5)
            np.testing.assert_allclose(pin.log3(r1 @ r0.T) / eps, jac[3:, j], atol=1e-5)


@pytest.mark.parametrize("make", [follower_model, leader_model])
def test_dynamics_use_the_armature(make):
    arm = make()
    rng = np.random.default_rng(2)
    q, dq, tau = _random_q(arm, rng), rng.normal(size=arm.nq), rng.normal(size=arm.nq)
    m = arm.mass_matrix(q)
    np.testing.assert_allclose(m, m.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(m) > 0)
    np.testing.assert_allclose(arm.armature, WAM_ARMATURE)
    # Same link inertias without armature: the difference is exactly diag(armature).
    bare = arm.model.copy()
    bare.armature = np.zeros(arm.nq)
    m_bare = pin.crba(bare, bare.createData(), q)
    m_bare = np.triu(m_bare) + np.triu(m_bare, 1).T
    np.testing.assert_allclose(m - m_bare, np.diag(WAM_ARMATURE), atol=1e-12)
    ddq = arm.forward_dynamics(q, dq, tau)
    np.testing.assert_allclose(ddq, np.linalg.solve(m, tau - arm.nonlinear_effects(q, dq)), rtol=1e-8, atol=1e-8)
    # Gravity torque holds the arm: zero acceleration at rest.
    np.testing.assert_allclose(arm.forward_dynamics(q, np.zeros(arm.nq), arm.gravity(q)), 0.0, atol=1e-9)


def test_default_leader_wrist_reproduces_the_follower_orientation():
    follower, leader = follower_model(), leader_model()
    np.testing.assert_allclose(leader.fk(np.zeros(7))[1], np.eye(3), atol=1e-12)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = _random_q(follower, rng)
        np.testing.assert_allclose(leader.fk(q)[1], follower.fk(q)[1], atol=1e-9)


def test_configurable_wrist_axes():
    axes = ("x", [0.0, 0.6, 0.8], "-z")
    leader = leader_model(wrist_axes=axes)
    q = np.array([0.3, 0.5, -0.2, 1.1, 0.4, -0.7, 1.3])
    r4 = leader_model().link_poses(q)[4][1]  # the forearm frame does not depend on the wrist axes
    expected = r4 @ _rot([1, 0, 0], 0.4) @ _rot([0, 0.6, 0.8], -0.7) @ _rot([0, 0, -1], 1.3)
    np.testing.assert_allclose(leader.fk(q)[1], expected, atol=1e-9)
    with pytest.raises(ValueError, match="wrist axis"):
        leader_model(wrist_axes=("x", "w", "z"))
    with pytest.raises(ValueError, match="3 joints"):
        leader_model(wrist_axes=("x", "y"))


def test_clamp_and_bad_shapes():
    arm = follower_model()
    q = np.array([5.0, -5.0, 0.0, -2.0, 2.0, 0.1, -9.0])
    clamped = arm.clamp(q)
    np.testing.assert_allclose(clamped, [2.6, -2.0, 0.0, -0.9, 1.24, 0.1, -3.0])
    assert arm.within_limits(clamped) and not arm.within_limits(q)
    with pytest.raises(ValueError, match=r"q has shape \(6,\)"):
        arm.fk(np.zeros(6))


def test_link_poses_trace_the_skeleton():
    poses = follower_model().link_poses(np.zeros(7))
    assert len(poses) == 8
    np.testing.assert_allclose(poses[3][0], [0.045, 0.0, 0.55], atol=1e-12)  # elbow offset
    np.testing.assert_allclose(poses[-1][0], [0.0, 0.0, 0.9109], atol=1e-12)


@pytest.mark.parametrize("make", [follower_model, lambda: leader_model(wrist_axes=("x", [0, 0.6, 0.8], "-z"))])
def test_urdf_export_round_trips_through_pinocchio(make):
    arm = make()
    model = pin.buildModelFromXML(arm_to_urdf(arm))
    data = model.createData()
    assert tuple(model.names[1:]) == arm.joint_names
    np.testing.assert_allclose(model.lowerPositionLimit, arm.lower_rad)
    np.testing.assert_allclose(model.upperPositionLimit, arm.upper_rad)
    q = _random_q(arm, np.random.default_rng(4))
    pin.framesForwardKinematics(model, data, q)
    tool = data.oMf[model.getFrameId("tool")]
    pos, rot = arm.fk(q)
    np.testing.assert_allclose(tool.translation, pos, atol=1e-7)
    np.testing.assert_allclose(tool.rotation, rot, atol=1e-7)
    np.testing.assert_allclose(pin.computeGeneralizedGravity(model, data, q), arm.gravity(q), atol=1e-6)
