"""The task ladder's scenes (lift, place; hang beside them): success and failure on hand-built states, the
randomization, the cameras, and the scripted operators through the bridge."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tp_wam_bridge.config_io import ConfigError, from_dict, to_dict
from tp_wam_bridge.msgs.convert import HandCommandData
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import PlaceTaskConfig, SceneConfig, SimCellConfig, with_task
from tp_wam_bridge.sim.demo_writer import run_episode
from tp_wam_bridge.sim.hand import SimHand
from tp_wam_bridge.sim.render import COASTER, TREE
from tp_wam_bridge.sim.scene import TASK_PHASES, TaskScene, rot_z
from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig

DT = 0.002


def _scene(task: str, seed: int = 3):
    cfg = with_task(SimCellConfig(), task)
    scene = TaskScene(cfg.scene, cfg.hand_geometry, cfg.hand, task)
    scene.reset(np.random.default_rng(seed))
    return scene, SimHand(cfg.hand, 2.0)


def _body_grasp_pose(scene, height=0.06, pitch=0.75, across=0.0):
    """Tool pose of a power grasp: approach from the robot's side pitched down, grasp point on the mug's axis."""
    a = float(np.arctan2(scene.mug_pos[1], scene.mug_pos[0]))
    d = np.array([np.cos(a) * np.cos(pitch), np.sin(a) * np.cos(pitch), -np.sin(pitch)])
    ex = np.array([np.sin(a), -np.cos(a), 0.0])
    rot = np.column_stack([ex, np.cross(d, ex), d])
    point = scene.mug_pos + np.array([0.0, 0.0, height]) + ex * across
    return point - d * scene.hand_geometry.grasp_offset_m, rot


def _hand(scene, hand, pos, rot, grasp_velocity, seconds, t0=0.0):
    hand.set_command(HandCommandData(0.0, 0.0, grasp_velocity))
    t = t0
    for _ in range(int(seconds / DT)):
        hand.step(DT)
        t += DT
        scene.update(t, pos, rot, hand)
    return t


def _hold(scene, hand, pos, rot, seconds, t0):
    t = t0
    for _ in range(int(round(seconds / DT))):
        t += DT
        scene.update(t, pos, rot, hand)
    return t


# ---------------------------------------------------------------------------------------------------- lift
def test_lift_grasped_and_held_up_for_the_hold_time_succeeds():
    scene, hand = _scene("lift")
    pos, rot = _body_grasp_pose(scene)
    t = _hand(scene, hand, pos, rot, 1.5, 1.0)
    assert scene.status().mug_state == "grasped" and scene.status().phase == "grasped"
    np.testing.assert_allclose(hand.q[1:], scene.hand_config.contact_angle_rad)  # stalled around the body
    up = pos + np.array([0.0, 0.0, 0.12])
    t = _hold(scene, hand, up, rot, 0.6, t)
    st = scene.status()
    assert st.phase == "lifted" and not st.success  # up, but not for 1 s yet
    t = _hold(scene, hand, up, rot, 0.5, t)
    st = scene.status()
    assert st.phase == "held" and st.success and list(st.reached) == ["grasped", "lifted", "held"]
    assert st.reached["held"] - st.reached["lifted"] == pytest.approx(1.0, abs=3 * DT)


def test_lift_too_low_or_dropped_before_the_hold_fails():
    scene, hand = _scene("lift")
    pos, rot = _body_grasp_pose(scene)
    t = _hand(scene, hand, pos, rot, 1.5, 1.0)
    t = _hold(scene, hand, pos + np.array([0.0, 0.0, 0.08]), rot, 2.0, t)  # 8 cm: below the 10 cm
    assert scene.status().phase == "grasped" and not scene.status().success
    up = pos + np.array([0.0, 0.0, 0.15])
    t = _hold(scene, hand, up, rot, 0.5, t)
    _hand(scene, hand, up, rot, -1.5, 1.0, t)  # let go after 0.5 s of the 1 s
    st = scene.status()
    assert st.phase == "lifted" and not st.success and st.mug_state == "on_table"
    assert scene.mug_height_m() == 0.0


def test_body_grasp_tolerances_follow_the_hand_geometry():
    scene, hand = _scene("lift")
    ok = scene.body_grasp_check(*_body_grasp_pose(scene))
    assert ok.ok and abs(ok.values["across_m"]) < 1e-9 and abs(ok.values["depth_m"]) < 1e-9
    assert scene.body_grasp_check(*_body_grasp_pose(scene, across=0.02)).ok  # 2 cm off sideways: still wraps
    assert not scene.body_grasp_check(*_body_grasp_pose(scene, across=0.035)).ok
    assert not scene.body_grasp_check(*_body_grasp_pose(scene, pitch=np.pi / 2)).ok  # top-down: cannot open
    assert not scene.body_grasp_check(*_body_grasp_pose(scene, height=0.095)).ok  # above the rim margin
    # Closing beside the body grasps nothing: the fingers close fully.
    pos, rot = _body_grasp_pose(scene)
    _hand(scene, hand, pos + rot[:, 2] * 0.06, rot, 1.5, 2.0)  # 6 cm short of the body
    st = scene.status()
    assert st.mug_state == "on_table" and st.phase == "none" and hand.finger_rad > 2.4
    assert any("beside the mug's body" in e for e in st.events)


# ---------------------------------------------------------------------------------------------------- place
def _carry_to(scene, pos, rot, bottom_target):
    """The tool pose that puts the held mug's bottom centre at bottom_target (same orientation)."""
    return pos + (bottom_target - scene.mug_pos), rot


def _place(scene, hand, xy_offset=(0.0, 0.0), release_height=0.01):
    pos, rot = _body_grasp_pose(scene)
    t = _hand(scene, hand, pos, rot, 1.5, 1.0)
    up = pos + np.array([0.0, 0.0, 0.10])
    t = _hold(scene, hand, up, rot, 0.1, t)
    assert scene.status().phase == "carried"
    target = scene.coaster_center + np.array([*xy_offset, release_height])
    pos2, rot2 = _carry_to(scene, up, rot, target)
    t = _hold(scene, hand, pos2, rot2, 0.1, t)
    t = _hand(scene, hand, pos2, rot2, -1.5, 1.0, t)
    return pos2, rot2, t


def test_place_set_down_on_the_coaster_and_let_go_succeeds_once_the_hand_is_clear():
    scene, hand = _scene("place")
    assert scene.coaster_center is not None
    pos, rot, t = _place(scene, hand)
    st = scene.status()
    assert st.mug_state == "on_table" and st.phase == "placed"
    assert list(st.reached) == ["grasped", "carried", "over_coaster", "placed"]
    assert not st.success  # open, but the fingers are still around the body
    assert scene.mug_tilt_rad() < 1e-5 and scene.mug_height_m() == 0.0
    back = pos - rot[:, 2] * 0.08 + np.array([0.0, 0.0, 0.05])
    _hold(scene, hand, back, rot, 0.1, t)
    assert scene.status().success and scene.success_now()


def test_place_off_the_coaster_fails():
    scene, hand = _scene("place")
    pos, rot, t = _place(scene, hand, xy_offset=(0.045, 0.0))  # 4.5 cm off: beyond the 3 cm tolerance
    _hold(scene, hand, pos + np.array([0.0, 0.0, 0.15]), rot, 0.1, t)
    st = scene.status()
    assert st.mug_state == "on_table" and st.phase == "carried" and not st.success  # never within 3 cm
    assert any("set down off the coaster" in e for e in st.events)


def test_place_dropped_from_above_the_coaster_falls_over_and_fails():
    scene, hand = _scene("place")
    pos, rot, t = _place(scene, hand, release_height=0.08)
    _hold(scene, hand, pos + np.array([0.0, 0.0, 0.15]), rot, 0.1, t)
    st = scene.status()
    assert st.mug_state == "fallen" and "placed" not in st.reached and not st.success
    assert scene.mug_tilt_rad() == pytest.approx(np.pi / 2)
    assert any("dropped from" in e for e in st.events)


def test_place_released_tilted_falls_over():
    scene, hand = _scene("place")
    pos, rot = _body_grasp_pose(scene)
    t = _hand(scene, hand, pos, rot, 1.5, 1.0)
    pivot = scene.mug_pos.copy()
    tilt = rot_z(0.0) @ np.array([[1, 0, 0], [0, np.cos(0.5), -np.sin(0.5)], [0, np.sin(0.5), np.cos(0.5)]])
    pos_t = pivot + tilt @ (pos - pivot) + np.array([0.0, 0.0, 0.01])
    t = _hold(scene, hand, pos_t, tilt @ rot, 0.05, t)
    _hand(scene, hand, pos_t, tilt @ rot, -1.5, 1.0, t)
    assert scene.status().mug_state == "fallen"


# ---------------------------------------------------------------------------------------------------- hang
def test_hang_released_while_aligned_hangs_and_elsewhere_drops():
    """The hang rung through TaskScene (MugHangScene is the same class; test_hand_scene has the details)."""
    down = np.diag([1.0, -1.0, -1.0])
    for release_aligned in (True, False):
        scene, hand = _scene("hang")
        assert not scene.success_now() and scene.coaster_center is None and scene.has_tree
        x = scene.mug_rot[:, 1]
        rot = rot_z(float(np.arctan2(x[1], x[0]))) @ down
        pos = scene.bar_point(0.055) - rot[:, 2] * scene.hand_geometry.grasp_offset_m
        t = _hand(scene, hand, pos, rot, 1.5, 1.0)
        lifted = pos + np.array([0.0, 0.0, 0.2])
        t = _hold(scene, hand, lifted, rot, 0.01, t)
        hole_tool = rot.T @ (scene.hole_center() - lifted)
        axis = scene.peg_axis
        y = scene.mug_rot[:, 1]
        rot_h = rot_z(np.arctan2(axis[1], axis[0]) - np.arctan2(y[1], y[0])) @ rot
        hole = scene.peg_origin + axis * (scene.config.tree.trunk_radius_m + 0.06)
        pos_h = hole - rot_h @ hole_tool
        if not release_aligned:
            pos_h = pos_h + np.array([0.0, 0.0, 0.05])  # 5 cm above the peg: not aligned
        t = _hold(scene, hand, pos_h, rot_h, 0.01, t)
        _hand(scene, hand, pos_h, rot_h, -1.5, 1.0, t)
        st = scene.status()
        assert st.phases == TASK_PHASES["hang"] == ("none", "grasped", "carried", "aligned", "hung")
        if release_aligned:
            assert st.success and st.phase == "hung" and st.mug_state == "hung"
        else:
            assert not st.success and st.phase == "carried" and st.mug_state == "on_table"


# ---------------------------------------------------------------------------------------------------- scenes
def test_every_task_draws_the_same_mug_for_a_seed_and_place_adds_a_coaster(sim_spec):
    layouts = {t: SimCell(with_task(SimCellConfig(), t), sim_spec, seed=17).layout for t in TASK_PHASES}
    assert layouts["lift"] == layouts["hang"]  # the hang scene is the one of before the ladder
    assert dataclasses.replace(layouts["place"], coaster_xy_m=None) == layouts["hang"]
    pc = PlaceTaskConfig()
    xs = [SimCell(with_task(SimCellConfig(), "place"), sim_spec, seed=s).layout.coaster_xy_m for s in range(30)]
    assert all(pc.coaster_x_m[0] <= x <= pc.coaster_x_m[1] and pc.coaster_y_m[0] <= y <= pc.coaster_y_m[1]
               for x, y in xs)
    assert len(set(xs)) == 30


def test_scene_ranges_are_checked():
    bad = to_dict(SimCellConfig())
    bad["scene"]["place"]["coaster_y_m"] = [0.05, 0.2]  # over the mug's start region
    with pytest.raises(ConfigError, match="overlaps the mug's start region"):
        from_dict(SimCellConfig, bad)
    bad = to_dict(SimCellConfig())
    bad["scene"]["place"]["coaster_x_m"] = [0.9, 1.2]  # off the table
    with pytest.raises(ConfigError, match="must lie on the table"):
        from_dict(SimCellConfig, bad)
    bad = to_dict(SimCellConfig())
    bad["scene"]["lift"]["height_m"] = 0.0
    with pytest.raises(ConfigError, match="height_m"):
        from_dict(SimCellConfig, bad)
    assert from_dict(SimCellConfig, to_dict(with_task(SimCellConfig(), "place"))).task == "place"
    assert SceneConfig().tolerances == from_dict(SimCellConfig, {}).scene.tolerances  # hang's, unchanged


def _count(rgb, color, tol=12):
    return int((np.abs(rgb.astype(int) - np.array(color)).max(axis=2) <= tol).sum())


def test_the_front_camera_shows_the_coaster_in_place_and_the_tree_only_in_hang(sim_spec):
    counts = {}
    for task in TASK_PHASES:
        cell = SimCell(with_task(SimCellConfig(), task), sim_spec, seed=5)
        front = cell.render("front")
        counts[task] = (_count(front, COASTER), _count(front, TREE, tol=30))
    assert counts["place"][0] > 50 and counts["lift"][0] == 0 and counts["hang"][0] == 0
    assert counts["hang"][1] > 50 and counts["lift"][1] == 0 and counts["place"][1] == 0


# ---------------------------------------------------------------------------------------------------- operators
@pytest.mark.parametrize("task, style, seed", [("lift", "ph", 0), ("place", "mh", 1)])
def test_scripted_operator_does_the_task_through_the_bridge(sim_spec, task, style, seed):
    res = run_episode(seed, sim_spec, with_task(SimCellConfig(), task), TeleoperatorConfig(style=style),
                      bag_path=None)
    assert res.success, (res.reason, res.events[-4:], res.operator_log[-4:])
    assert res.phase == TASK_PHASES[task][-1] and list(res.reached) == list(TASK_PHASES[task][1:])
    assert res.task == task and (res.strategy == "ph") == (style == "ph")


def test_mh_operators_draw_several_strategies(sim_spec):
    from tp_wam_bridge.sim.teleoperator import ScriptedTeleoperator

    for task in ("lift", "place"):
        cfg = with_task(SimCellConfig(), task)
        cell = SimCell(cfg, sim_spec, seed=0)
        names, pitches = set(), set()
        for seed in range(12):
            cell.reset(seed)
            op = ScriptedTeleoperator(TeleoperatorConfig(style="mh"), cfg, cell.follower_model, cell.leader_model,
                                      cell.layout, seed, cell.follower.q)
            assert op.failure is None, op.failure
            names.add(op.strategy.name)
            pitches.add(round(op.strategy.approach_pitch_rad, 3))
        assert len(names) >= 3 and len(pitches) == 12, (task, names)


def test_tools_refuse_an_unknown_task_listing_the_known_ones(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    for tool in ("sim_teleop_success.py", "sim_demos.py"):
        args = ["--task", "stack", "--seeds", "1"] if tool == "sim_teleop_success.py" else [
            "--task", "stack", "--episodes", "1", "--out", str(tmp_path / "demos")]
        proc = subprocess.run([sys.executable, str(root / "tools" / tool), *args], capture_output=True, text=True,
                              timeout=120, cwd=root)
        assert proc.returncode == 2, (tool, proc.stderr[-500:])
        assert "unknown task 'stack'; known tasks: lift, place, hang" in proc.stderr, tool
    assert not (tmp_path / "demos").exists()
