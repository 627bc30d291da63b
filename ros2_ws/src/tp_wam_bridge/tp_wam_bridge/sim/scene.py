"""The scenes of the task ladder after the paper's real task: a table, a mug with a handle, and per task a goal.

Tasks (SimCellConfig.task; easiest first):
- `lift`: grasp the mug around its body (SceneConfig.body_grasp: a power grasp, see BodyGraspTolerances for the
  hand's geometry) and hold it at least `lift.height_m` above the table for `lift.hold_s`.
  Phases: none < grasped < lifted < held. Success = held (latched once the hold is complete).
- `place`: grasp it around its body, carry it and set it down upright on a coaster drawn at random on the free
  table area, then let go. Released low (bottom <= `place.set_down_height_m`) and upright, the mug stands where it
  is; released higher or tilted, it falls over. Phases: none < grasped < carried < over_coaster < placed.
  Success = the mug stands on the coaster (centre within `place.center_tolerance_m`), upright, the hand open and
  clear of it (grasp point `place.clear_m` outside the body or above the rim).
- `hang`: the paper's mug-hang, unchanged (geometry and tolerances of datasets recorded before the ladder).

The logic is kinematic, not a contact simulation:
- grasp: the fingers close through the contact angle while the hand's grasp point is around the handle's
  outer bar (hang: radial, height, yaw and tilt tolerances) or around the body (lift, place); the fingers then
  stall at the contact angle and the mug is carried rigidly with the hand;
- carried: a grasped mug lifted clear of the table;
- aligned: a carried mug whose handle hole is around the peg (lateral, vertical, along-peg, angle and tilt
  tolerances);
- hung: the hand opens while aligned; the mug settles onto the peg with the top of its handle resting on it.
  Opening anywhere else drops the mug onto the table below (upright, keeping its yaw) or off the table.
Hang success = the mug hangs on the peg and the hand has let go of it at the end of the episode; the phase
reached (none < grasped < carried < aligned < hung) is reported as well.

The mug frame has its origin at the bottom centre, z along the mug's axis, x toward the handle and y along
the handle's hole axis. The peg frame has its origin on the trunk's axis at the peg's height, x along the peg.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tp_wam_bridge.sim.config import DEFAULT_TASK, HandGeometry, HandSimConfig, SceneConfig, check_task

TASK_PHASES = {
    "lift": ("none", "grasped", "lifted", "held"),
    "place": ("none", "grasped", "carried", "over_coaster", "placed"),
    "hang": ("none", "grasped", "carried", "aligned", "hung"),
}
PHASES = TASK_PHASES["hang"]  # the mug-hang's phases (the default task)
Z = np.array([0.0, 0.0, 1.0])


def phases_of(task: str) -> tuple[str, ...]:
    """The phases of `task` in order (none first, the success phase last)."""
    return TASK_PHASES[check_task(task)]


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
    coaster_xy_m: tuple[float, float] | None = None  # place only


@dataclass(frozen=True)
class TaskStatus:
    phase: str  # furthest phase reached (hang: none, grasped, carried, aligned, hung; see TASK_PHASES)
    success: bool  # the task's success test (hang: the mug hangs on the peg and the hand has let go)
    mug_state: str  # on_table, grasped, hung, fallen (on the table, tipped over), off_table
    reached: dict[str, float] = field(default_factory=dict)  # phase -> first time reached [s]
    events: tuple[str, ...] = ()
    task: str = DEFAULT_TASK

    @property
    def phases(self) -> tuple[str, ...]:
        return TASK_PHASES[self.task]

    @property
    def phase_index(self) -> int:
        return self.phases.index(self.phase)

    @property
    def success_phase(self) -> str:
        return self.phases[-1]


@dataclass(frozen=True)
class Check:
    """A tolerance check: ok, and the measured values (for logs and tests)."""

    ok: bool
    values: dict[str, float]


def rot_y(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class TaskScene:
    """The mug and the goal of one task of the ladder, advanced once per control cycle by `update`."""

    def __init__(self, config: SceneConfig, hand_geometry: HandGeometry, hand_config: HandSimConfig,
                 task: str = DEFAULT_TASK):
        self.task = check_task(task)
        self.phases = TASK_PHASES[self.task]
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
            # Drawn after the others, so a seed's mug, tree and peg are the same on every rung.
            coaster_xy_m=((float(rng.uniform(*c.place.coaster_x_m)), float(rng.uniform(*c.place.coaster_y_m)))
                          if self.task == "place" else None),
        )
        self._peg_origin = np.array([*self.layout.tree_xy_m, c.table_height_m + c.tree.peg_height_m])
        self._peg_axis = rot_z(self.layout.peg_yaw_rad)[:, 0]
        self._peg_across = np.cross(Z, self._peg_axis)
        self.mug_pos = np.array([*self.layout.mug_xy_m, c.table_height_m])
        self.mug_rot = rot_z(self.layout.mug_yaw_rad)
        self.mug_state = "on_table"
        self._hand_to_mug: tuple[np.ndarray, np.ndarray] | None = None
        self._last_finger = None
        self._lifted_since: float | None = None
        self._hand_clear = False
        self._hand_open = True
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

    @property
    def coaster_center(self) -> np.ndarray | None:
        """The coaster's centre on the table (place), else None."""
        xy = self.layout.coaster_xy_m
        return None if xy is None else np.array([*xy, self.config.table_height_m])

    @property
    def has_tree(self) -> bool:
        return self.task == "hang"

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

    def body_grasp_check(self, tool_pos: np.ndarray, tool_rot: np.ndarray) -> Check:
        """The power grasp around the mug's body (lift, place): see BodyGraspTolerances for the geometry."""
        mug, tol = self.config.mug, self.config.body_grasp
        ez = self.mug_rot[:, 2]
        g = self.grasp_point(tool_pos, tool_rot) - self.mug_pos
        height = float(g @ ez)
        approach = tool_rot[:, 2]
        tilt = _angle_between(approach, -ez)  # 0: straight down along the mug's axis
        across_axis = approach - ez * float(approach @ ez)
        if np.linalg.norm(across_axis) < 1e-6:
            depth, across = 0.0, float(np.linalg.norm(g - ez * height))
        else:
            a = across_axis / np.linalg.norm(across_axis)
            side = np.cross(ez, a)
            radial = g - ez * height
            depth = -float(radial @ a)  # > 0: the axis lies beyond the grasp point
            across = float(radial @ side)
        closing = float(np.arcsin(min(1.0, abs(float(tool_rot[:, 0] @ ez)))))
        ok = (
            abs(across) <= tol.across_m
            and -tol.depth_near_m <= depth <= tol.depth_far_m
            and tol.height_min_m <= height <= mug.height_m - tol.height_top_margin_m
            and tol.approach_min_rad <= tilt <= tol.approach_max_rad
            and closing <= tol.closing_tilt_rad
        )
        return Check(ok, {"across_m": across, "depth_m": depth, "height_m": height, "approach_rad": tilt,
                          "closing_tilt_rad": closing})

    def mug_height_m(self) -> float:
        """The mug's bottom centre above the table [m]."""
        return float(self.mug_pos[2] - self.config.table_height_m)

    def mug_tilt_rad(self) -> float:
        return _angle_between(self.mug_rot[:, 2], Z)

    def coaster_check(self) -> Check:
        """The mug's centre over the coaster's (horizontally) and upright (place)."""
        p = self.config.place
        c = self.coaster_center
        off = float(np.hypot(*(self.mug_pos[:2] - c[:2])))
        tilt = self.mug_tilt_rad()
        return Check(off <= p.center_tolerance_m and tilt <= p.upright_tilt_rad,
                     {"center_offset_m": off, "tilt_rad": tilt})

    def hand_clear_of_mug(self, tool_pos: np.ndarray, tool_rot: np.ndarray) -> bool:
        """The hand's grasp point `place.clear_m` outside the mug's body or above its rim."""
        mug, clear = self.config.mug, self.config.place.clear_m
        g = self.grasp_point(tool_pos, tool_rot) - self.mug_pos
        ez = self.mug_rot[:, 2]
        height = float(g @ ez)
        radial = float(np.linalg.norm(g - ez * height))
        return height >= mug.height_m + clear or radial >= mug.radius_m + clear

    def success_now(self) -> bool:
        """The task's success test on the current state (evaluation ends once it has held a while)."""
        if self.task == "hang":
            return self.mug_state == "hung"
        if self.task == "lift":
            return "held" in self.reached
        return (self.mug_state == "on_table" and self.coaster_check().ok and self._hand_open
                and self._hand_clear)

    # -------------------------------------------------------------------- the task logic, once per cycle
    def update(self, t_s: float, tool_pos: np.ndarray, tool_rot: np.ndarray, hand) -> None:
        """Advance the grasp/carry/hang logic after the arm and the hand moved (hand: a `SimHand`)."""
        finger = hand.finger_rad
        contact = self.hand_config.contact_angle_rad
        last = finger if self._last_finger is None else self._last_finger
        self._last_finger = finger
        self._hand_open = finger < contact - self.hand_config.release_margin_rad
        if self.mug_state in ("on_table", "hung"):
            if self.task == "place":
                self._hand_clear = self.hand_clear_of_mug(tool_pos, tool_rot)
            if last < contact <= finger:
                if self.task == "hang":
                    check, where = self.grasp_check(tool_pos, tool_rot), "beside the handle"
                else:
                    check, where = self.body_grasp_check(tool_pos, tool_rot), "beside the mug's body"
                if check.ok:
                    self._grasp(t_s, tool_pos, tool_rot, hand, check)
                else:
                    self._log(t_s, f"fingers closed {where} (" + _fmt(check.values) + ")")
            return
        if self.mug_state != "grasped":
            return
        rot_rel, pos_rel = self._hand_to_mug
        self.mug_rot = tool_rot @ rot_rel
        self.mug_pos = tool_pos + tool_rot @ pos_rel
        if finger < contact - self.hand_config.release_margin_rad:
            self._release(t_s, hand)
            return
        height = self.mug_height_m()
        if self.task == "lift":
            lift = self.config.lift
            if height >= lift.height_m:
                self._reach("lifted", t_s)
                self._lifted_since = t_s if self._lifted_since is None else self._lifted_since
                if t_s - self._lifted_since >= lift.hold_s - 1e-9:
                    self._reach("held", t_s)
            else:
                self._lifted_since = None
            return
        if height >= self.config.tolerances.lift_m:
            self._reach("carried", t_s)
            if self.task == "hang" and "aligned" not in self.reached and self.hang_ok():
                self._reach("aligned", t_s)
        # Over the coaster, at any height once carried (it is lowered onto it below the carried height).
        if (self.task == "place" and "carried" in self.reached and "over_coaster" not in self.reached
                and self.coaster_check().ok):
            self._reach("over_coaster", t_s)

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
        self._lifted_since = None
        if self.task == "place":
            self._release_place(t_s)
            return
        if self.task == "lift":
            self._drop()
            self._log(t_s, f"released: {self.mug_state}")
            return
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

    def _release_place(self, t_s: float) -> None:
        p = self.config.place
        height, tilt = self.mug_height_m(), self.mug_tilt_rad()
        if height <= p.set_down_height_m and tilt <= p.upright_tilt_rad:
            self._drop()  # stands where it is, upright
            if self.mug_state == "on_table":
                check = self.coaster_check()
                if check.ok:
                    self._reach("placed", t_s)
                    self._log(t_s, f"set down on the coaster ({_fmt(check.values)})")
                else:
                    self._log(t_s, f"set down off the coaster ({_fmt(check.values)})")
            return
        self._fall_over()
        self._log(t_s, f"dropped from {height:.3f} m, tilted {tilt:.2f} rad: {self.mug_state}")

    def _fall_over(self) -> None:
        """Released too high or tilted: the mug lands on its side where it was (or falls off the table)."""
        self._drop()
        if self.mug_state != "on_table":
            return
        x_axis = self.mug_rot[:, 0]
        yaw = float(np.arctan2(x_axis[1], x_axis[0]))
        self.mug_rot = rot_z(yaw) @ rot_y(np.pi / 2)  # axis horizontal, handle pointing up
        self.mug_pos = self.mug_pos + np.array([0.0, 0.0, self.config.mug.radius_m]) - self.mug_rot[:, 2] * 0.5 * \
            self.config.mug.height_m
        self.mug_state = "fallen"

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
        for name in self.phases[1:]:
            if name in self.reached:
                phase = name
        return TaskStatus(
            phase=phase,
            success=self.success_now(),
            mug_state=self.mug_state,
            reached=dict(self.reached),
            events=tuple(self.events),
            task=self.task,
        )


MugHangScene = TaskScene  # the name before the ladder (the hang task is TaskScene's default)


def _fmt(values: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.3f}" for k, v in values.items())
