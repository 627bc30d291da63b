"""The mug-hang scene after the paper's real task: a table, a mug with a handle, a tree with one peg.

The logic is kinematic, not a contact simulation:
- grasp: the fingers close through the contact angle while the hand's grasp point is around the handle's
  outer bar (radial, height, yaw and tilt tolerances); the fingers then stall at the contact angle and the
  mug is carried rigidly with the hand;
- carried: a grasped mug lifted clear of the table;
- aligned: a carried mug whose handle hole is around the peg (lateral, vertical, along-peg, angle and tilt
  tolerances);
- hung: the hand opens while aligned; the mug settles onto the peg with the top of its handle resting on it.
  Opening anywhere else drops the mug onto the table below (upright, keeping its yaw) or off the table.
Success = the mug hangs on the peg and the hand has let go of it at the end of the episode; the phase
reached (none < grasped < carried < aligned < hung) is reported as well.

The mug frame has its origin at the bottom centre, z along the mug's axis, x toward the handle and y along
the handle's hole axis. The peg frame has its origin on the trunk's axis at the peg's height, x along the peg.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tp_wam_bridge.sim.config import HandGeometry, HandSimConfig, SceneConfig

PHASES = ("none", "grasped", "carried", "aligned", "hung")
Z = np.array([0.0, 0.0, 1.0])


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _angle_between_lines(u: np.ndarray, v: np.ndarray) -> float:
    """Angle between two lines (direction sign ignored) [rad]."""
    c = abs(float(np.dot(u, v))) / (np.linalg.norm(u) * np.linalg.norm(v) + 1e-12)
    return float(np.arccos(min(c, 1.0)))


def _angle_between(u: np.ndarray, v: np.ndarray) -> float:
    c = float(np.dot(u, v)) / (np.linalg.norm(u) * np.linalg.norm(v) + 1e-12)
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


@dataclass(frozen=True)
class SceneLayout:
    """What the episode seed randomized."""

    mug_xy_m: tuple[float, float]
    mug_yaw_rad: float
    tree_xy_m: tuple[float, float]
    peg_yaw_rad: float


@dataclass(frozen=True)
class TaskStatus:
    phase: str  # furthest phase reached: none, grasped, carried, aligned, hung
    success: bool  # the mug hangs on the peg and the hand has let go
    mug_state: str  # on_table, grasped, hung, off_table
    reached: dict[str, float] = field(default_factory=dict)  # phase -> first time reached [s]
    events: tuple[str, ...] = ()

    @property
    def phase_index(self) -> int:
        return PHASES.index(self.phase)


@dataclass(frozen=True)
class Check:
    """A tolerance check: ok, and the measured values (for logs and tests)."""

    ok: bool
    values: dict[str, float]


class MugHangScene:
    def __init__(self, config: SceneConfig, hand_geometry: HandGeometry, hand_config: HandSimConfig):
        self.config = config
        self.hand_geometry = hand_geometry
        self.hand_config = hand_config
        mug = config.mug
        # Handle hole in the mug frame: between the body and the outer bar, halfway up the handle.
        self.hole_in_mug = np.array([0.5 * (mug.radius_m + mug.handle_reach_m - mug.handle_bar_radius_m), 0.0,
                                     0.5 * (mug.handle_bottom_m + mug.handle_top_m)])
        self.hole_half_height_m = 0.5 * (mug.handle_top_m - mug.handle_bottom_m) - mug.handle_bar_radius_m
        self.reset(np.random.default_rng(0))

    # -------------------------------------------------------------------- randomization
    def reset(self, rng: np.random.Generator) -> SceneLayout:
        c = self.config
        self.layout = SceneLayout(
            mug_xy_m=(float(rng.uniform(*c.mug_x_m)), float(rng.uniform(*c.mug_y_m))),
            mug_yaw_rad=float(rng.uniform(*c.mug_yaw_rad)),
            tree_xy_m=(float(rng.uniform(*c.tree_x_m)), float(rng.uniform(*c.tree_y_m))),
            peg_yaw_rad=float(rng.uniform(*c.peg_yaw_rad)),
        )
        self._peg_origin = np.array([*self.layout.tree_xy_m, c.table_height_m + c.tree.peg_height_m])
        self._peg_axis = rot_z(self.layout.peg_yaw_rad)[:, 0]
        self._peg_across = np.cross(Z, self._peg_axis)
        self.mug_pos = np.array([*self.layout.mug_xy_m, c.table_height_m])
        self.mug_rot = rot_z(self.layout.mug_yaw_rad)
        self.mug_state = "on_table"
        self._hand_to_mug: tuple[np.ndarray, np.ndarray] | None = None
        self._last_finger = None
        self.reached: dict[str, float] = {}
        self.events: list[str] = []
        return self.layout

    # -------------------------------------------------------------------- geometry
    @property
    def peg_origin(self) -> np.ndarray:
        return self._peg_origin.copy()

    @property
    def peg_axis(self) -> np.ndarray:
        return self._peg_axis.copy()

    def peg_tip(self) -> np.ndarray:
        t = self.config.tree
        return self.peg_origin + self.peg_axis * (t.trunk_radius_m + t.peg_length_m)

    def grasp_point(self, tool_pos: np.ndarray, tool_rot: np.ndarray) -> np.ndarray:
        return tool_pos + tool_rot[:, 2] * self.hand_geometry.grasp_offset_m

    def to_world(self, point_in_mug: np.ndarray) -> np.ndarray:
        return self.mug_pos + self.mug_rot @ point_in_mug

    def hole_center(self) -> np.ndarray:
        return self.to_world(self.hole_in_mug)

    def bar_point(self, height_m: float) -> np.ndarray:
        """A point on the handle's outer bar, `height_m` above the mug's bottom, in the world."""
        return self.to_world(np.array([self.config.mug.handle_reach_m, 0.0, height_m]))

    # -------------------------------------------------------------------- checks
    def grasp_check(self, tool_pos: np.ndarray, tool_rot: np.ndarray) -> Check:
        mug, tol = self.config.mug, self.config.tolerances
        g = self.mug_rot.T @ (self.grasp_point(tool_pos, tool_rot) - self.mug_pos)
        radial = float(np.hypot(g[0] - mug.handle_reach_m, g[1]))
        height = float(g[2])
        yaw = _angle_between_lines(tool_rot[:, 0], self.mug_rot[:, 1])
        tilt = _angle_between(tool_rot[:, 2], -self.mug_rot[:, 2])
        margin = tol.grasp_height_margin_m
        ok = (
            radial <= tol.grasp_radial_m
            and mug.handle_bottom_m - margin <= height <= mug.handle_top_m + margin
            and yaw <= tol.grasp_yaw_rad
            and tilt <= tol.grasp_tilt_rad
        )
        return Check(ok, {"radial_m": radial, "height_m": height, "yaw_rad": yaw, "tilt_rad": tilt})

    def hang_ok(self) -> bool:
        """hang_check().ok, cheaply (evaluated every cycle while the mug is carried)."""
        tree, tol = self.config.tree, self.config.tolerances
        rel = self.mug_pos + self.mug_rot @ self.hole_in_mug - self._peg_origin
        along = float(rel @ self._peg_axis) - tree.trunk_radius_m
        return (
            abs(float(rel @ self._peg_across)) <= tol.hang_lateral_m
            and abs(float(rel[2])) <= tol.hang_vertical_m
            and tol.hang_min_along_m <= along <= tree.peg_length_m - tol.hang_tip_margin_m
            and abs(float(self.mug_rot[:, 1] @ self._peg_axis)) >= np.cos(tol.hang_angle_rad)
            and float(self.mug_rot[2, 2]) >= np.cos(tol.hang_tilt_rad)
        )

    def hang_check(self) -> Check:
        tree, tol = self.config.tree, self.config.tolerances
        rel = self.hole_center() - self.peg_origin
        axis = self.peg_axis
        across = np.cross(Z, axis)
        along = float(rel @ axis) - tree.trunk_radius_m
        lateral = float(rel @ across)
        vertical = float(rel @ Z)
        angle = _angle_between_lines(self.mug_rot[:, 1], axis)
        tilt = _angle_between(self.mug_rot[:, 2], Z)
        ok = (
            abs(lateral) <= tol.hang_lateral_m
            and abs(vertical) <= tol.hang_vertical_m
            and tol.hang_min_along_m <= along <= tree.peg_length_m - tol.hang_tip_margin_m
            and angle <= tol.hang_angle_rad
            and tilt <= tol.hang_tilt_rad
        )
        return Check(ok, {"along_m": along, "lateral_m": lateral, "vertical_m": vertical, "angle_rad": angle,
                          "tilt_rad": tilt})

    # -------------------------------------------------------------------- the task logic, once per cycle
    def update(self, t_s: float, tool_pos: np.ndarray, tool_rot: np.ndarray, hand) -> None:
        """Advance the grasp/carry/hang logic after the arm and the hand moved (hand: a `SimHand`)."""
        finger = hand.finger_rad
        contact = self.hand_config.contact_angle_rad
        last = finger if self._last_finger is None else self._last_finger
        self._last_finger = finger
        if self.mug_state in ("on_table", "hung"):
            if last < contact <= finger:
                check = self.grasp_check(tool_pos, tool_rot)
                if check.ok:
                    self._grasp(t_s, tool_pos, tool_rot, hand, check)
                else:
                    self._log(t_s, "fingers closed beside the handle (" + _fmt(check.values) + ")")
            return
        if self.mug_state != "grasped":
            return
        rot_rel, pos_rel = self._hand_to_mug
        self.mug_rot = tool_rot @ rot_rel
        self.mug_pos = tool_pos + tool_rot @ pos_rel
        if finger < contact - self.hand_config.release_margin_rad:
            self._release(t_s, hand)
            return
        if self.mug_pos[2] - self.config.table_height_m >= self.config.tolerances.lift_m:
            self._reach("carried", t_s)
            if "aligned" not in self.reached and self.hang_ok():
                self._reach("aligned", t_s)

    def _grasp(self, t_s, tool_pos, tool_rot, hand, check: Check) -> None:
        was_hung = self.mug_state == "hung"
        self.mug_state = "grasped"
        hand.blocked_at_rad = self.hand_config.contact_angle_rad
        self._hand_to_mug = (tool_rot.T @ self.mug_rot, tool_rot.T @ (self.mug_pos - tool_pos))
        self._reach("grasped", t_s)
        self._log(t_s, ("took the mug off the peg" if was_hung else "grasped the mug") + f" ({_fmt(check.values)})")

    def _release(self, t_s: float, hand) -> None:
        hand.blocked_at_rad = None
        self._hand_to_mug = None
        check = self.hang_check()
        if check.ok:
            self._settle_on_peg()
            self.mug_state = "hung"
            self._reach("hung", t_s)
            self._log(t_s, f"released on the peg: hung ({_fmt(check.values)})")
            return
        self._drop()
        self._log(t_s, f"released off the peg: {self.mug_state} ({_fmt(check.values)})")

    def _settle_on_peg(self) -> None:
        axis = self.peg_axis
        y = axis if float(self.mug_rot[:, 1] @ axis) >= 0 else -axis
        rot = np.column_stack([np.cross(y, Z), y, Z])
        check = self.hang_check()
        tree = self.config.tree
        along = check.values["along_m"] + tree.trunk_radius_m
        hole = self.peg_origin + axis * along - Z * (self.hole_half_height_m - tree.peg_radius_m)
        self.mug_rot = rot
        self.mug_pos = hole - rot @ self.hole_in_mug

    def _drop(self) -> None:
        c = self.config
        x_axis = self.mug_rot[:, 0]
        yaw = float(np.arctan2(x_axis[1], x_axis[0]))
        self.mug_rot = rot_z(yaw)
        x, y = float(self.mug_pos[0]), float(self.mug_pos[1])
        on_table = c.table_x_m[0] <= x <= c.table_x_m[1] and c.table_y_m[0] <= y <= c.table_y_m[1]
        self.mug_pos = np.array([x, y, c.table_height_m if on_table else c.table_height_m - 1.0])
        self.mug_state = "on_table" if on_table else "off_table"

    def _reach(self, phase: str, t_s: float) -> None:
        if phase not in self.reached:
            self.reached[phase] = t_s
            self._log(t_s, f"phase {phase}")

    def _log(self, t_s: float, text: str) -> None:
        self.events.append(f"t={t_s:.3f}s {text}")

    def status(self) -> TaskStatus:
        phase = "none"
        for name in PHASES[1:]:
            if name in self.reached:
                phase = name
        return TaskStatus(
            phase=phase,
            success=self.mug_state == "hung",
            mug_state=self.mug_state,
            reached=dict(self.reached),
            events=tuple(self.events),
        )


def _fmt(values: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.3f}" for k, v in values.items())
