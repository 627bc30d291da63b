"""The simulated BarrettHand and the mug-hang task logic (grasp, carry, align, hang, drop)."""

from __future__ import annotations

import numpy as np
import pytest

from tp_wam_bridge.msgs.convert import HandCommandData
from tp_wam_bridge.sim.config import HandSimConfig
from tp_wam_bridge.sim.hand import SimHand
from tp_wam_bridge.sim.scene import rot_z
from tp_wam_bridge.sim.scene_state import HOLE_NEAR_M, SCENE_STATE_NAMES, scene_state

DT = 0.002
DOWN = np.diag([1.0, -1.0, -1.0])


def _run_hand(hand, spread, grasp, seconds):
    hand.set_command(HandCommandData(0.0, spread, grasp))
    for _ in range(int(seconds / DT)):
        hand.step(DT)


def test_hand_velocity_control_and_ranges():
    hand = SimHand(HandSimConfig(), max_velocity_rad_s=2.0)
    _run_hand(hand, 0.0, 1.0, 0.5)
    assert 0.4 < hand.q[1] < 0.5 and np.allclose(hand.q[1:], hand.q[1])  # ~1 rad/s after a 30 ms lag
    assert hand.q[0] == 0.0
    _run_hand(hand, 0.5, 5.0, 3.0)  # grasp command above the limit: clipped to 2 rad/s
    assert hand.command.grasp_velocity_rad_s == 2.0
    np.testing.assert_allclose(hand.q[1:], 2.443)  # closed, stopped at the joint range
    assert hand.dq[1] == 0.0 and hand.q[0] > 1.0
    _run_hand(hand, -3.0, -2.0, 3.0)
    np.testing.assert_allclose(hand.q, 0.0)
    state = hand.state(1.5)
    assert state.stamp_s == 1.5 and state.q_rad.shape == (4,)


def test_hand_stalls_on_a_held_object():
    hand = SimHand(HandSimConfig(), max_velocity_rad_s=2.0)
    hand.blocked_at_rad = 1.0
    _run_hand(hand, 0.0, 1.5, 2.0)
    np.testing.assert_allclose(hand.q[1:], 1.0)


def _grasp_pose(scene, height=0.055):
    """Tool pose whose grasp point is on the handle's bar, hand pointing down, closing along the hole axis."""
    x = scene.mug_rot[:, 1]
    rot = rot_z(float(np.arctan2(x[1], x[0]))) @ DOWN
    offset = scene.hand_geometry.grasp_offset_m
    return scene.bar_point(height) - rot[:, 2] * offset, rot


def _close(scene, hand, pos, rot, t0=0.0, seconds=1.0):
    hand.set_command(HandCommandData(0.0, 0.0, 1.5))
    t = t0
    for _ in range(int(seconds / DT)):
        hand.step(DT)
        t += DT
        scene.update(t, pos, rot, hand)
    return t


def _open(scene, hand, pos, rot, t0, seconds=1.0):
    hand.set_command(HandCommandData(0.0, 0.0, -1.5))
    t = t0
    for _ in range(int(seconds / DT)):
        hand.step(DT)
        t += DT
        scene.update(t, pos, rot, hand)
    return t


def _hang_pose(scene, hold_pos, hold_rot, depth=0.06):
    """Move the held mug rigidly so its handle hole sits on the peg, hole axis along the peg."""
    hole_tool = hold_rot.T @ (scene.hole_center() - hold_pos)
    axis = scene.peg_axis
    # Rotate the hand about the vertical so the hole axis lines up with the peg.
    y = scene.mug_rot[:, 1]
    turn = np.arctan2(axis[1], axis[0]) - np.arctan2(y[1], y[0])
    rot = rot_z(turn) @ hold_rot
    target_hole = scene.peg_origin + axis * (scene.config.tree.trunk_radius_m + depth)
    return target_hole - rot @ hole_tool, rot


@pytest.fixture()
def parts(cell):
    return cell.scene, SimHand(cell.config.hand, 2.0)


def test_grasp_carry_align_hang_success(parts):
    scene, hand = parts
    pos, rot = _grasp_pose(scene)
    t = _close(scene, hand, pos, rot)
    st = scene.status()
    assert st.mug_state == "grasped" and st.phase == "grasped" and not st.success
    np.testing.assert_allclose(hand.q[1:], scene.hand_config.contact_angle_rad)  # stalled on the handle
    # Carry: the mug moves rigidly with the hand.
    lifted = pos + np.array([0.0, 0.0, 0.2])
    hole_before = scene.hole_center() - pos
    scene.update(t, lifted, rot, hand)
    np.testing.assert_allclose(scene.hole_center() - lifted, hole_before, atol=1e-12)
    assert scene.status().phase == "carried"
    hang_pos, hang_rot = _hang_pose(scene, lifted, rot)
    scene.update(t + DT, hang_pos, hang_rot, hand)
    assert scene.hang_check().ok and scene.status().phase == "aligned"
    t = _open(scene, hand, hang_pos, hang_rot, t + DT)
    st = scene.status()
    assert st.mug_state == "hung" and st.phase == "hung" and st.success
    assert list(st.reached) == ["grasped", "carried", "aligned", "hung"]
    # Settled with the handle's top on the peg, upright, hole axis along the peg.
    assert abs(float(scene.mug_rot[:, 1] @ scene.peg_axis)) > 0.999 and scene.mug_rot[2, 2] > 0.999
    # The hand moving away leaves it there.
    scene.update(t + 1.0, hang_pos + np.array([0.0, 0.0, 0.2]), hang_rot, hand)
    assert scene.status().success


def test_relative_scene_values_are_the_grasp_and_hang_geometry(parts):
    """The privileged relative values: the grasp point in the mug frame, the handle hole in the peg frame."""
    scene, hand = parts
    col = {n: i for i, n in enumerate(SCENE_STATE_NAMES)}
    pos, rot = _grasp_pose(scene, height=0.055)
    v = scene_state(scene, pos, rot)
    # On the handle's bar, 5.5 cm above the mug's bottom.
    np.testing.assert_allclose(v[[col["grasp_in_mug_x"], col["grasp_in_mug_y"], col["grasp_in_mug_z"]]],
                               [scene.config.mug.handle_reach_m, 0.0, 0.055], atol=1e-12)
    assert v[col["mug_from_coaster_x"]] == v[col["mug_from_coaster_y"]] == 0.0  # no coaster on the hang scene
    t = _close(scene, hand, pos, rot)
    lifted = pos + np.array([0.0, 0.0, 0.2])
    scene.update(t, lifted, rot, hand)
    hang_pos, hang_rot = _hang_pose(scene, lifted, rot, depth=0.06)
    for shift_m, ok in ((0.0, True), (0.02, False)):  # 2 cm across the peg: outside its 1.5 cm tolerance
        across = np.cross([0.0, 0.0, 1.0], scene.peg_axis)
        scene.update(t + DT, hang_pos + across * shift_m, hang_rot, hand)
        v = scene_state(scene, hang_pos + across * shift_m, hang_rot)
        hole = v[[col["hole_along_peg"], col["hole_across_peg"], col["hole_above_peg"]]]
        np.testing.assert_allclose(hole, [0.06, shift_m, 0.0], atol=1e-9)
        assert scene.hang_check().ok == ok
    # The grasp point stays on the bar while the mug is carried (it moves with the hand).
    np.testing.assert_allclose(v[col["grasp_in_mug_x"]], scene.config.mug.handle_reach_m, atol=1e-9)
    # Far from the peg the hole's values stop at the near field (the world values still say where it is).
    far = hang_pos + np.array([0.0, 0.0, 0.3])
    scene.update(t + 2 * DT, far, hang_rot, hand)
    v = scene_state(scene, far, hang_rot)
    assert v[col["hole_above_peg"]] == HOLE_NEAR_M and abs(scene.hang_check().values["vertical_m"] - 0.3) < 1e-9


def test_closing_beside_the_handle_grasps_nothing(parts):
    scene, hand = parts
    pos, rot = _grasp_pose(scene)
    _close(scene, hand, pos + rot[:, 1] * 0.03, rot, seconds=2.0)
    st = scene.status()
    assert st.mug_state == "on_table" and st.phase == "none"
    assert hand.finger_rad > 2.4  # closed on nothing
    assert any("beside the handle" in e for e in st.events)


def test_grasp_needs_the_hand_turned_to_the_handle(parts):
    scene, hand = parts
    pos, rot = _grasp_pose(scene)
    bar = pos + rot[:, 2] * scene.hand_geometry.grasp_offset_m
    rot2 = rot_z(0.8) @ rot  # 46 deg off, the tolerance is 30 deg
    _close(scene, hand, bar - rot2[:, 2] * scene.hand_geometry.grasp_offset_m, rot2)
    assert scene.status().mug_state == "on_table"


def test_release_off_the_peg_drops_the_mug_on_the_table(parts):
    scene, hand = parts
    pos, rot = _grasp_pose(scene)
    t = _close(scene, hand, pos, rot)
    away = pos + np.array([-0.1, 0.05, 0.15])
    _open(scene, hand, away, rot, t)
    st = scene.status()
    assert st.mug_state == "on_table" and st.phase == "carried" and not st.success
    assert scene.mug_pos[2] == scene.config.table_height_m and scene.mug_rot[2, 2] == 1.0
    assert any("released off the peg" in e for e in st.events)


def test_misaligned_release_near_the_peg_does_not_hang(parts):
    scene, hand = parts
    pos, rot = _grasp_pose(scene)
    t = _close(scene, hand, pos, rot)
    lifted = pos + np.array([0.0, 0.0, 0.2])
    scene.update(t, lifted, rot, hand)
    hang_pos, hang_rot = _hang_pose(scene, lifted, rot)
    tilted = rot_z(0.7) @ hang_rot  # 40 deg off the peg axis
    scene.update(t + DT, hang_pos, tilted, hand)
    assert not scene.hang_check().ok
    _open(scene, hand, hang_pos, tilted, t + DT)
    assert not scene.status().success


def test_layout_is_random_in_the_region_and_deterministic(sim_config, sim_spec):
    from tp_wam_bridge.sim.cell import SimCell

    a, b = SimCell(sim_config, sim_spec, seed=11), SimCell(sim_config, sim_spec, seed=11)
    assert a.layout == b.layout
    layouts = [SimCell(sim_config, sim_spec, seed=s).layout for s in range(20)]
    assert len({lay.mug_xy_m for lay in layouts}) == 20
    sc = sim_config.scene
    for lay in layouts:
        assert sc.mug_x_m[0] <= lay.mug_xy_m[0] <= sc.mug_x_m[1] and sc.mug_y_m[0] <= lay.mug_xy_m[1] <= sc.mug_y_m[1]
        assert sc.mug_yaw_rad[0] <= lay.mug_yaw_rad <= sc.mug_yaw_rad[1]
        assert sc.tree_x_m[0] <= lay.tree_xy_m[0] <= sc.tree_x_m[1]
    a.reset(12)
    assert a.layout != b.layout and a.layout == SimCell(sim_config, sim_spec, seed=12).layout


def test_sim_config_yaml_round_trip_and_key_errors(tmp_path, sim_config):
    from tp_wam_bridge.config_io import ConfigError, save_yaml
    from tp_wam_bridge.sim.config import load_sim_config

    path = tmp_path / "sim.yaml"
    save_yaml(sim_config, path)
    assert load_sim_config(path) == sim_config
    path.write_text(path.read_text().replace("mug_x_m:", "mug_xx_m:"))
    with pytest.raises(ConfigError, match=r"scene\.mug_xx_m: unknown key"):
        load_sim_config(path)
    path.write_text("hand:\n  contact_angle_rad: 3.5\n")
    with pytest.raises(ConfigError, match=r"hand\.contact_angle_rad: must lie inside finger_range_rad") as info:
        load_sim_config(path)
    # Errors from worker processes (demo writer, success script) reach the parent intact.
    import pickle

    again = pickle.loads(pickle.dumps(info.value))
    assert str(again) == str(info.value) and again.key == "hand.contact_angle_rad"
