"""Configuration of the simulated cell (frozen dataclasses, loaded from YAML with config_io, saved beside demos).

Lengths in m, angles in rad, times in s. All positions are in the follower's base frame (at the shoulder,
z up, x forward); the table top lies below the shoulder where the WAM's base plate stands on it.
`SimCellConfig()` is the default cell; `load_sim_config(path)` reads one from YAML.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field

from tp_wam_bridge.config_io import ConfigError, load_yaml


def _check_len(values, n: int, key: str) -> None:
    if len(values) != n:
        raise ConfigError(key, f"expected {n} values, got {len(values)}")


def _check_range(pair, key: str) -> None:
    if len(pair) != 2 or not pair[0] <= pair[1]:
        raise ConfigError(key, f"expected [low, high] with low <= high, got {list(pair)}")


@dataclass(frozen=True)
class ArmSimConfig:
    """One simulated arm: where it starts and its joint friction."""

    initial_q_rad: tuple[float, ...]
    viscous_damping_nm_s: tuple[float, ...] = (1.5, 1.5, 0.8, 0.8, 0.15, 0.15, 0.05)
    coulomb_friction_nm: tuple[float, ...] = (1.0, 1.0, 0.5, 0.5, 0.1, 0.1, 0.05)

    def validate(self) -> None:
        for key in ("initial_q_rad", "viscous_damping_nm_s", "coulomb_friction_nm"):
            _check_len(getattr(self, key), 7, key)
        for key in ("viscous_damping_nm_s", "coulomb_friction_nm"):
            if min(getattr(self, key)) < 0:
                raise ConfigError(key, "must be >= 0")


# Ready pose: hand above the table, pointing down (the IK of the teleoperator starts from here).
READY_Q_RAD = (0.0, 0.75, 0.0, 1.95, 0.0, 0.44, 0.0)


@dataclass(frozen=True)
class DynamicsConfig:
    control_period_s: float = 0.002  # 500 Hz: the cell spec's control rate must match
    substeps: int = 1  # integration steps per control cycle (the control law is held over the cycle)
    velocity_fault_rad_s: float = 50.0  # a joint faster than this means the simulation diverged
    follower_with_hand: bool = True
    leader_wrist_axes: tuple[str, str, str] = ("z", "y", "z")
    follower: ArmSimConfig = field(default_factory=lambda: ArmSimConfig(READY_Q_RAD))
    leader: ArmSimConfig = field(default_factory=lambda: ArmSimConfig(READY_Q_RAD))

    def validate(self) -> None:
        if not self.control_period_s > 0:
            raise ConfigError("control_period_s", "must be > 0")
        if self.substeps < 1:
            raise ConfigError("substeps", f"must be >= 1, got {self.substeps}")


@dataclass(frozen=True)
class HandSimConfig:
    """The simulated BarrettHand: spread + 3 fingers' proximal joints, driven by velocity commands."""

    velocity_time_constant_s: float = 0.03  # first-order lag of the joint velocity behind the command
    spread_range_rad: tuple[float, float] = (0.0, 3.14159)
    finger_range_rad: tuple[float, float] = (0.0, 2.443)
    contact_angle_rad: float = 1.0  # proximal angle at which the fingers touch the mug handle
    release_margin_rad: float = 0.3  # opening this far below contact lets go of the handle
    initial_q_rad: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def validate(self) -> None:
        _check_range(self.spread_range_rad, "spread_range_rad")
        _check_range(self.finger_range_rad, "finger_range_rad")
        if not self.finger_range_rad[0] < self.contact_angle_rad < self.finger_range_rad[1]:
            raise ConfigError("contact_angle_rad", "must lie inside finger_range_rad")
        if not self.velocity_time_constant_s > 0:
            raise ConfigError("velocity_time_constant_s", "must be > 0")


@dataclass(frozen=True)
class MugGeometry:
    """A mug: body cylinder from its bottom centre (mug frame: z = axis, x = toward the handle, y = hole axis)."""

    radius_m: float = 0.04
    height_m: float = 0.10
    handle_reach_m: float = 0.075  # mug axis to the centre line of the handle's outer bar
    handle_bottom_m: float = 0.025  # where the handle meets the body (heights above the bottom)
    handle_top_m: float = 0.085
    handle_bar_radius_m: float = 0.007


@dataclass(frozen=True)
class TreeGeometry:
    """A mug tree: a vertical trunk on a foot, one horizontal peg."""

    trunk_radius_m: float = 0.015
    trunk_height_m: float = 0.36
    peg_height_m: float = 0.28  # peg axis above the table
    peg_length_m: float = 0.12
    peg_radius_m: float = 0.008
    foot_radius_m: float = 0.07


@dataclass(frozen=True)
class TaskTolerances:
    # Grasp: the hand's grasp point around the handle's outer bar.
    grasp_radial_m: float = 0.02  # grasp point to the bar's axis
    grasp_height_margin_m: float = 0.01  # beyond the bar's ends
    grasp_yaw_rad: float = 0.52  # closing direction vs the handle's hole axis (either sign)
    grasp_tilt_rad: float = 0.52  # approach axis vs the mug's axis
    lift_m: float = 0.03  # mug bottom above the table: carried
    # Hang: the handle's hole around the peg.
    hang_lateral_m: float = 0.015  # hole centre to the peg axis, horizontally across the peg
    hang_vertical_m: float = 0.02  # hole centre to the peg axis, vertically
    hang_min_along_m: float = 0.02  # along the peg, from the trunk
    hang_tip_margin_m: float = 0.005  # along the peg, short of its tip
    hang_angle_rad: float = 0.44  # hole axis vs peg axis (either sign)
    hang_tilt_rad: float = 0.52  # mug axis vs vertical


# The task ladder (easiest first), after the paper's Lift -> ... -> Tool Hang spectrum. `hang` is the paper's
# real-robot mug-hang and the default, so configs, bags and datasets from before the ladder mean `hang`.
TASKS = ("lift", "place", "hang")
DEFAULT_TASK = "hang"


class UnknownTaskError(ConfigError):
    """A task name that is not one of TASKS."""

    def __init__(self, name: str, key: str = "task"):
        super().__init__(key, f"unknown task {name!r}; known tasks: {', '.join(TASKS)}")


def check_task(name: str, key: str = "task") -> str:
    """`name` if it is a known task, else UnknownTaskError listing the known ones."""
    if name not in TASKS:
        raise UnknownTaskError(name, key)
    return name


@dataclass(frozen=True)
class BodyGraspTolerances:
    """The power grasp around the mug's body (lift, place): what the BarrettHand really tolerates.

    Geometry (HandGeometry, MugGeometry): the finger pivots sit 4.5 cm either side of the palm centre (9 cm
    apart) and each finger is 6 + 5 cm long; the mug's body is 8 cm across. Straight down over the mug the open
    fingers would clear its rim by 5 mm minus the finger's own 1.1 cm radius, so a top-down grasp does not fit:
    the hand comes from the side (or obliquely from above the side), palm toward the body, fingers closing
    around it in a plane across the mug's axis. With the palm on the body the grasp point (4 cm beyond the palm
    face) is on the mug's axis. The fingers still wrap the body while its axis is up to 2.5 cm off the palm
    centre sideways (the pivots, 4.5 cm out, still straddle a 4 cm radius around it), up to 3 cm further than
    the grasp point (11 cm fingers reach past the far side) and 1 cm nearer (the palm's pads give).
    """

    across_m: float = 0.025  # mug axis to the grasp point, sideways (along the closing direction)
    depth_near_m: float = 0.01  # mug axis nearer than the grasp point (palm pressed into the body)
    depth_far_m: float = 0.03  # mug axis beyond the grasp point (palm short of the body)
    height_min_m: float = 0.02  # grasp point above the mug's bottom
    height_top_margin_m: float = 0.01  # grasp point below the rim
    approach_min_rad: float = 0.52  # approach axis vs straight down: steeper does not open around the body
    approach_max_rad: float = 1.75  # ... and at most a little upward of horizontal
    closing_tilt_rad: float = 0.52  # closing direction (tool x) out of the plane across the mug's axis

    def validate(self) -> None:
        for key in ("across_m", "depth_near_m", "depth_far_m", "height_min_m", "height_top_margin_m"):
            if getattr(self, key) < 0:
                raise ConfigError(key, "must be >= 0")
        if not 0 <= self.approach_min_rad < self.approach_max_rad:
            raise ConfigError("approach_min_rad", "expected 0 <= approach_min_rad < approach_max_rad")


@dataclass(frozen=True)
class LiftTaskConfig:
    """`lift`: grasp the mug (around its body) and hold it this high above the table for this long."""

    height_m: float = 0.10  # mug bottom above the table
    hold_s: float = 1.0

    def validate(self) -> None:
        if not self.height_m > 0:
            raise ConfigError("height_m", "must be > 0")
        if not self.hold_s > 0:
            raise ConfigError("hold_s", "must be > 0")


@dataclass(frozen=True)
class PlaceTaskConfig:
    """`place`: grasp, carry and set the mug down upright on a coaster drawn at random, then let go."""

    coaster_x_m: tuple[float, float] = (0.56, 0.72)  # coaster centre (the free table area beside the mug)
    coaster_y_m: tuple[float, float] = (-0.22, -0.04)
    coaster_radius_m: float = 0.055
    center_tolerance_m: float = 0.03  # mug centre to coaster centre
    upright_tilt_rad: float = 0.26  # mug axis vs vertical when let go (and when standing)
    set_down_height_m: float = 0.03  # released with its bottom at most this high it stands; higher, it falls over
    clear_m: float = 0.03  # the hand is clear once its grasp point is this far outside the body (or above the rim)
    min_gap_m: float = 0.02  # between the coaster's region and the mug's start region (edges)

    def validate(self) -> None:
        _check_range(self.coaster_x_m, "coaster_x_m")
        _check_range(self.coaster_y_m, "coaster_y_m")
        for key in ("coaster_radius_m", "center_tolerance_m", "upright_tilt_rad", "set_down_height_m", "clear_m"):
            if not getattr(self, key) > 0:
                raise ConfigError(key, "must be > 0")


@dataclass(frozen=True)
class SceneConfig:
    """The scene and its randomization (uniform in each range, drawn from the episode seed).

    Every task draws the mug, tree and peg from the same stream in the same order (so a seed gives the same mug
    pose on every rung); `place` then draws its coaster. The tree stands only in the `hang` scene.
    """

    table_height_m: float = -0.35  # table top below the shoulder
    table_x_m: tuple[float, float] = (-0.25, 1.05)
    table_y_m: tuple[float, float] = (-0.75, 0.75)
    mug_x_m: tuple[float, float] = (0.62, 0.72)
    mug_y_m: tuple[float, float] = (0.13, 0.23)
    mug_yaw_rad: tuple[float, float] = (-2.1, -1.05)  # direction of the handle (-pi/2: toward -y)
    tree_x_m: tuple[float, float] = (0.64, 0.70)  # trunk position
    tree_y_m: tuple[float, float] = (-0.28, -0.22)
    peg_yaw_rad: tuple[float, float] = (3.0, 3.28)  # peg direction out of the trunk (pi: toward the robot)
    mug: MugGeometry = field(default_factory=MugGeometry)
    tree: TreeGeometry = field(default_factory=TreeGeometry)
    tolerances: TaskTolerances = field(default_factory=TaskTolerances)
    body_grasp: BodyGraspTolerances = field(default_factory=BodyGraspTolerances)
    lift: LiftTaskConfig = field(default_factory=LiftTaskConfig)
    place: PlaceTaskConfig = field(default_factory=PlaceTaskConfig)

    def validate(self) -> None:
        for key in ("table_x_m", "table_y_m", "mug_x_m", "mug_y_m", "mug_yaw_rad", "tree_x_m", "tree_y_m",
                    "peg_yaw_rad"):
            _check_range(getattr(self, key), key)
        p = self.place
        for key, (lo, hi), (tlo, thi) in (("coaster_x_m", p.coaster_x_m, self.table_x_m),
                                          ("coaster_y_m", p.coaster_y_m, self.table_y_m)):
            if lo - p.coaster_radius_m < tlo or hi + p.coaster_radius_m > thi:
                raise ConfigError(f"place.{key}", f"the coaster ({[lo, hi]} +- {p.coaster_radius_m} m) must lie "
                                  f"on the table ({[tlo, thi]})")
        # The coaster is drawn on the free table area: its region keeps clear of where the mug starts.
        reach = p.coaster_radius_m + self.mug.radius_m + p.min_gap_m
        gap_x = max(p.coaster_x_m[0] - self.mug_x_m[1], self.mug_x_m[0] - p.coaster_x_m[1])
        gap_y = max(p.coaster_y_m[0] - self.mug_y_m[1], self.mug_y_m[0] - p.coaster_y_m[1])
        if max(gap_x, gap_y) < reach:
            raise ConfigError("place.coaster_y_m", f"the coaster region overlaps the mug's start region: centres "
                              f"must be >= {reach:.3f} m apart along x or y (coaster + mug radius + min_gap_m), "
                              f"are {max(gap_x, gap_y):.3f} m")


@dataclass(frozen=True)
class HandGeometry:
    """Where things are on the hand, in the tool frame (z = approach axis out of the palm)."""

    palm_offset_m: float = 0.10  # palm surface beyond the tool plate
    palm_radius_m: float = 0.045
    grasp_offset_m: float = 0.14  # grasp point (between the fingers at contact) beyond the tool plate
    finger_base_m: float = 0.045  # finger pivots from the palm centre
    proximal_m: float = 0.06
    distal_m: float = 0.05
    finger_radius_m: float = 0.011


@dataclass(frozen=True)
class FrontCameraConfig:
    """The fixed third-person camera: eye, look-at point and world up."""

    eye_m: tuple[float, float, float] = (1.45, -0.85, 0.42)
    target_m: tuple[float, float, float] = (0.56, -0.05, -0.18)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


@dataclass(frozen=True)
class WristCameraConfig:
    """The wrist camera, in the tool frame: eye and look-at point; its image 'up' is the tool's -x."""

    eye_m: tuple[float, float, float] = (0.0, -0.14, 0.06)
    target_m: tuple[float, float, float] = (0.0, 0.0, 0.22)
    up: tuple[float, float, float] = (-1.0, 0.0, 0.0)


@dataclass(frozen=True)
class RenderConfig:
    front: FrontCameraConfig = field(default_factory=FrontCameraConfig)
    wrist: WristCameraConfig = field(default_factory=WristCameraConfig)
    near_m: float = 0.02
    antialias: bool = False  # cv2.LINE_AA: smoother edges, slower


@dataclass(frozen=True)
class SimCellConfig:
    """The whole simulated cell."""

    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    hand: HandSimConfig = field(default_factory=HandSimConfig)
    hand_geometry: HandGeometry = field(default_factory=HandGeometry)
    scene: SceneConfig = field(default_factory=SceneConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    start_time_s: float = 0.0  # sim time of the first state (bag stamps start here)
    task: str = DEFAULT_TASK  # one of TASKS: lift, place, hang

    def validate(self) -> None:
        if self.start_time_s < 0:
            raise ConfigError("start_time_s", "must be >= 0")
        check_task(self.task)


def with_task(config: SimCellConfig, task: str | None) -> SimCellConfig:
    """`config` with its task set to `task` (checked; None keeps the config's own task)."""
    if task is None:
        return config
    return dataclasses.replace(config, task=check_task(task))


def load_sim_config(path: str | os.PathLike) -> SimCellConfig:
    return load_yaml(SimCellConfig, path)
