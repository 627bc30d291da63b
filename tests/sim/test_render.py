"""Synthetic cameras: native size, the mug and the peg visible, the wrist view moving with the arm."""

from __future__ import annotations

import numpy as np

from tp_wam_bridge.model.ik import solve_ik
from tp_wam_bridge.sim.render import HANDLE, MUG, PEG, Camera, look_at
from tp_wam_bridge.sim.scene import rot_z

DOWN = np.diag([1.0, -1.0, -1.0])


def _near(img, color, tol=40) -> int:
    """Pixels within `tol` of a colour or of a shaded version of it (flat shading scales the colour)."""
    c = np.array(color, dtype=np.float32)
    px = img.reshape(-1, 3).astype(np.float32)
    # Project each pixel onto the colour's direction: shaded versions are k * colour, k in [0.5, 1].
    k = np.clip(px @ c / (c @ c), 0.5, 1.0)
    return int((np.linalg.norm(px - k[:, None] * c, axis=1) < tol).sum())


def _projected(cell, camera, point):
    cam = cell.renderer.cameras[camera]
    p = cam.to_cam(np.asarray(point)[None])
    return cam.project(p)[0], p[0, 2]


def test_images_have_the_spec_size(cell, sim_spec):
    for cam in sim_spec.cameras:
        img = cell.render(cam.name)
        assert img.dtype == np.uint8 and img.shape == (cam.height, cam.width, 3)


def test_front_camera_shows_mug_and_peg_where_they_are(cell):
    img = cell.render("front")
    assert _near(img, MUG) > 40 and _near(img, PEG) > 20 and _near(img, HANDLE) > 5
    (u, v), depth = _projected(cell, "front", cell.scene.mug_pos + [0, 0, 0.05])
    assert depth > 0 and 0 <= u < img.shape[1] and 0 <= v < img.shape[0]
    patch = img[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4]
    assert _near(patch, MUG) > 20, "the mug is not drawn where it projects"
    # Move the mug 20 cm: its pixels move to where it now projects.
    cell.scene.mug_pos = cell.scene.mug_pos + np.array([-0.2, 0.0, 0.0])
    moved = cell.render("front")
    (u2, v2), _ = _projected(cell, "front", cell.scene.mug_pos + [0, 0, 0.05])
    assert np.hypot(u2 - u, v2 - v) > 15
    assert _near(moved[int(v2) - 3:int(v2) + 4, int(u2) - 3:int(u2) + 4], MUG) > 20
    assert _near(moved[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4], MUG) < 5


def test_wrist_view_changes_with_the_arm_and_sees_the_handle_before_grasping(cell):
    start = cell.render("wrist")
    scene, arm = cell.scene, cell.follower_model
    x = -scene.mug_rot[:, 1]
    rot = rot_z(float(np.arctan2(x[1], x[0]))) @ DOWN
    above = scene.bar_point(0.055) + np.array([0.0, 0.0, 0.10])
    offset = np.array([0, 0, cell.config.hand_geometry.grasp_offset_m])
    res = solve_ik(arm, above, rot, cell.follower.q, offset_m=offset)
    assert res.success
    cell.follower.q = res.q_rad
    pre_grasp = cell.render("wrist")
    assert np.abs(pre_grasp.astype(int) - start.astype(int)).mean() > 10
    assert _near(pre_grasp, HANDLE) > 30 and _near(pre_grasp, MUG) > 100
    # The fixed camera does not move with the arm, but it sees the arm move.
    front = cell.render("front")
    assert front.shape == start.shape and np.abs(front.astype(int) - start.astype(int)).sum() > 0


def test_points_behind_the_camera_are_clipped(sim_spec):
    cam = Camera(sim_spec.camera("front"), near_m=0.02)
    cam.set_pose(*look_at([0, 0, 0], [1, 0, 0], [0, 0, 1]))
    from tp_wam_bridge.sim.render import Painter

    img = np.zeros((cam.height, cam.width, 3), np.uint8)
    p = Painter(cam, antialias=False)
    # A floor polygon that extends behind the camera, and a capsule from behind to in front of it.
    p.polygon(np.array([[-2.0, -1, -0.5], [2, -1, -0.5], [2, 1, -0.5], [-2, 1, -0.5]]), (0, 200, 0))
    p.capsule(np.array([-1.0, 0, 0.1]), np.array([1.0, 0, 0.1]), 0.02, (200, 0, 0))
    p.paint(img)
    assert img[-1, cam.width // 2, 1] == 200  # floor reaches the bottom edge
    assert (img[..., 0] == 200).any()
