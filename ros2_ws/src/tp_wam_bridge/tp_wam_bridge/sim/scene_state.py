"""The simulated cell's true scene state: the privileged low-dim observation (Robomimic's low_dim `object`).

One name list for every task of the ladder, so datasets of all rungs share one layout; a value a task does not
have (the coaster outside `place`, the tree outside `hang`) is a constant 0. Published as a
sensor_msgs/JointState (`position` = values, `name` = SCENE_STATE_NAMES) on the spec's `scene.topic`.

The mug's orientation is two columns of its rotation matrix (the handle direction x and the mug axis z, the
continuous 6-D rotation representation of Zhou et al., CVPR 2019) rather than a yaw angle: a yaw wraps at
+-pi (a network sees a jump of 2 pi between two nearly equal poses) and says nothing once the mug is tilted or
fallen, while the unit vectors are continuous in the pose and bounded in [-1, 1]. The peg direction is
(cos, sin) of its yaw for the same reason. Positions are world coordinates [m]; the mug's is its bottom centre.

The relative values at the end are the same scene seen from where it matters, as Robomimic's `object` keys
carry `gripper_to_cube_pos` beside the cube's pose: the hand's grasp point in the mug's frame (the quantities
the grasp check reads), the mug's bottom from the coaster (place) and the handle hole's centre in the peg's
frame (along from the trunk's surface, across, above the peg's axis: what the hang check reads; clipped to
+-HOLE_NEAR_M). A policy in joint space would otherwise have to learn the arm's forward kinematics to within the
1.5 cm the hang allows.
The built-in specs keep the world values only; `cell_sim_privileged_relative` adds these.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SCENE_STATE_NAMES = (
    "mug_x", "mug_y", "mug_z",                      # bottom centre [m]
    "mug_handle_x", "mug_handle_y", "mug_handle_z",  # unit vector toward the handle (mug frame x)
    "mug_up_x", "mug_up_y", "mug_up_z",              # unit vector along the mug's axis (mug frame z)
    "coaster_x", "coaster_y",                        # coaster centre [m] (place; 0 otherwise)
    "peg_x", "peg_y", "peg_z",                       # peg root on the tree's axis [m] (hang; 0 otherwise)
    "peg_dir_x", "peg_dir_y",                        # (cos, sin) of the peg's yaw (hang; 0 otherwise)
    "grasp_in_mug_x", "grasp_in_mug_y", "grasp_in_mug_z",  # the hand's grasp point in the mug frame [m]
    "mug_from_coaster_x", "mug_from_coaster_y",      # mug bottom centre minus coaster centre [m] (place; 0 otherwise)
    "hole_along_peg", "hole_across_peg", "hole_above_peg",  # handle hole in the peg frame [m], clipped (hang; else 0)
)


# The hole's values are clipped to this near field [m]: carried across the cell they span +-0.4 m, which a
# normalizer maps to the same unit range as the last centimetres before the peg, where the hang is decided
# (1.5 cm across; docs/results.md "`hang`: relative scene values ...").
HOLE_NEAR_M = 0.08


def scene_state(scene, tool_pos: np.ndarray, tool_rot: np.ndarray) -> np.ndarray:
    """The values of SCENE_STATE_NAMES for a `TaskScene` now and the follower's tool pose, float64 (24,)."""
    out = np.zeros(len(SCENE_STATE_NAMES))
    out[0:3] = scene.mug_pos
    out[3:6] = scene.mug_rot[:, 0]
    out[6:9] = scene.mug_rot[:, 2]
    coaster = scene.coaster_center
    if coaster is not None:
        out[9:11] = coaster[:2]
    if scene.has_tree:
        out[11:14] = scene.peg_origin
        out[14:16] = scene.peg_axis[:2]
    out[16:19] = scene.mug_rot.T @ (scene.grasp_point(tool_pos, tool_rot) - scene.mug_pos)
    if coaster is not None:
        out[19:21] = scene.mug_pos[:2] - coaster[:2]
    if scene.has_tree:
        hang = scene.hang_check().values
        hole = np.array([hang["along_m"], hang["lateral_m"], hang["vertical_m"]])
        out[21:24] = np.clip(hole, -HOLE_NEAR_M, HOLE_NEAR_M)
    return out


def scene_columns(joints: tuple[str, ...]) -> np.ndarray:
    """Indices into SCENE_STATE_NAMES of a spec's `scene.joints` (ValueError naming unknown ones)."""
    unknown = [j for j in joints if j not in SCENE_STATE_NAMES]
    if unknown:
        raise ValueError(f"scene values {unknown} are not provided by the simulated cell "
                         f"(it provides {list(SCENE_STATE_NAMES)})")
    return np.array([SCENE_STATE_NAMES.index(j) for j in joints], dtype=np.intp)


@dataclass(frozen=True)
class SceneState:
    """The scene values of a spec's `scene.joints` (in that order) at `stamp_s` [s]."""

    stamp_s: float
    names: tuple[str, ...]
    values: np.ndarray
