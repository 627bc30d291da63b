"""The ROS venv's pinocchio (2.7 on the shared kit: its RNEA, CRBA and ABA ignore the armature) gives the WAM the
same dynamics as the main venv's: the simulated cell of `sim_cell`, the bridge's feed-forward and its push
estimate on ROS are the lockstep evaluation's."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy", reason="rclpy is not installed: these tests need a sourced ROS 2 Jazzy")


def test_the_ros_venvs_dynamics_carry_the_armature():
    from tp_wam_bridge.model import dynamics
    from tp_wam_bridge.model.wam import follower_model

    arm = follower_model(with_hand=True)
    q = np.array([0.1, 0.8, -0.3, 1.9, 0.2, 0.3, 0.1])
    dq = np.array([0.5, 0.3, -0.8, 0.4, 0.1, 0.1, 0.1])
    tau = np.array([1.0, 2.0, 0.5, 0.3, 0.1, 0.1, 0.05])
    # measured in the main venv (pinocchio 4.1, armature built in): the same numbers here
    np.testing.assert_allclose(np.diag(dynamics.mass_matrix(arm.model, arm.data, q)),
                               [1.787418, 1.820158, 0.500691, 0.367907, 0.005871, 0.020954, 0.002039], atol=2e-6)
    np.testing.assert_allclose(dynamics.aba(arm.model, arm.data, q, dq, tau),
                               [0.215297, 15.346506, 0.366643, 9.055763, 20.066904, -22.258924, 10.334342], atol=2e-5)
    # the bridge's inertia feed-forward, on its own (copied, gravity-free) model
    from tp_wam_bridge.control.executor import _InertiaTorque

    np.testing.assert_allclose(_InertiaTorque(arm)(np.full(7, 0.3), np.full(7, 0.1), np.ones(7)),
                               [1.020252, 3.784749, 0.207112, 1.331068, 0.012624, 0.22439, 0.003361], atol=2e-6)
