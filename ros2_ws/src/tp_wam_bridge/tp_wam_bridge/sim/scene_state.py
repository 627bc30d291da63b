"""The simulated cell's true scene state: the privileged low-dim observation (Robomimic's low_dim `object`).

One name list for every task of the ladder, so datasets of all rungs share one layout; a value a task does not
have (the coaster outside `place`, the tree outside `hang`) is a constant 0. Published as a
sensor_msgs/JointState (`position` = values, `name` = SCENE_STATE_NAMES) on the spec's `scene.topic`.

The mug's orientation is two columns of its rotation matrix (the handle direction x and the mug axis z, the
continuous 6-D rotation representation of Zhou et al., CVPR 2019) rather than a yaw angle: a yaw wraps at
+-pi (a network sees a jump of 2 pi between two nearly equal poses) and says nothing once the mug is tilted or
fallen, while the unit vectors are continuous in the pose and bounded in [-1, 1]. The peg direction is
(cos, sin) of its yaw for the same reason. Positions are world coordinates [m]; the mug's is its bottom centre.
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
)


def scene_state(scene) -> np.ndarray:
    """The values of SCENE_STATE_NAMES for a `TaskScene` now, float64 (16,)."""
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
