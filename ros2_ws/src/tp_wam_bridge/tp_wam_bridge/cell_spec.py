"""The cell spec: one YAML file naming topics, joints, rates, image sizes, the state layout and the windows.

Recorder, converter, trainer, policy node and bridge all read it; datasets and checkpoints carry a copy.
Five ship with the package: `cell_real.yaml` (the lab's WAM cell), `cell_sim.yaml` (the simulated cell,
same topics, plus the simulator's true scene state on its own topic), `cell_sim_jpeg_held.yaml` (cell_sim with
the cameras as JPEG and the hand command held: the main job's cameras-only cell), `cell_sim_privileged.yaml` (the
simulated cell observed through that *privileged* scene state instead of cameras, as Robomimic's low_dim
datasets; no real cell has it), and `cell_sim_privileged_relative.yaml` (that scene state with its values relative
to the hand, the coaster and the peg). Load with `load_cell_spec(path_or_name)`; every inconsistency is a
`ConfigError` naming the key.

State vector s_t (Temporal Policy's state = action representation) is the concatenation of `state` fields in
order; with the defaults that is follower joint positions (7) + applied hand command velocities (2) = 9.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

import yaml

from tp_wam_bridge.config_io import ConfigError, from_dict, read_mapping, to_dict

# Where a state or low-dim conditioning field is read from.
#   follower / leader / hand: a sensor_msgs/JointState stream (fields position, velocity, effort)
#   hand_command_applied: tp_msgs/HandCommand as applied by the bridge (field velocity = [spread, grasp]; field
#          held = the same with every zero replaced by the last nonzero command before it: the button's last
#          press held, a level rather than a pulse; tp_policy_node.data.resampler.held_command)
#   scene: the simulated cell's true scene state (privileged: object poses no real cell measures), a
#          sensor_msgs/JointState whose `position` holds the values of SCENE_STATE_NAMES
#   follower_tool: the follower's tool frame computed from its joint encoders by forward kinematics
#          (tp_wam_bridge.model.wam.tool_pose_features; field position = TOOL_POSE_COLUMNS; conditioning only):
#          what the real cell knows from its encoders and kinematics, as Robomimic's eef_pos / eef_quat
Source = Literal["follower", "leader", "hand", "hand_command_applied", "scene", "follower_tool"]
# Columns of tp_msgs/HandCommand in the state vector [rad/s].
HAND_COMMAND_COLUMNS = ("bhand_spread_vel", "bhand_grasp_vel")
# Columns of the follower's tool pose: position [m] in the base frame, then the tool frame's x and z axes (a
# continuous 6D rotation, Zhou et al. 2019).
TOOL_POSE_COLUMNS = ("tool_x", "tool_y", "tool_z", "tool_xaxis_x", "tool_xaxis_y", "tool_xaxis_z",
                     "tool_zaxis_x", "tool_zaxis_y", "tool_zaxis_z")


@dataclass(frozen=True)
class JointGroupSpec:
    """A sensor_msgs/JointState stream and the joints it must carry (matched by name, not position)."""

    topic: str
    joints: tuple[str, ...]
    rate_hz: float

    def validate(self) -> None:
        _check_unique(self.joints, "joints")
        if not self.joints:
            raise ConfigError("joints", "must name at least one joint")
        _check_positive(self.rate_hz, "rate_hz")


@dataclass(frozen=True)
class HandSpec:
    """The BarrettHand: its joint-state stream and its command topics."""

    state: JointGroupSpec
    command_topic: str = "/bhand/command"
    applied_topic: str = "/bhand/command_applied"
    applied_rate_hz: float = 10.0
    max_velocity_rad_s: float = 2.0

    def validate(self) -> None:
        _check_positive(self.applied_rate_hz, "applied_rate_hz")
        _check_positive(self.max_velocity_rad_s, "max_velocity_rad_s")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics at the camera's native size (width x height) [pixels]."""

    fx: float
    fy: float
    cx: float
    cy: float

    def validate(self) -> None:
        _check_positive(self.fx, "fx")
        _check_positive(self.fy, "fy")


@dataclass(frozen=True)
class CameraSpec:
    """One camera: where it is published and at what size the policy sees it."""

    name: str
    topic: str
    transport: Literal["raw", "compressed"]  # sensor_msgs/Image or sensor_msgs/CompressedImage
    fps: float
    width: int  # native stream size [pixels]
    height: int
    policy_width: int  # size the converter and the policy node resize to [pixels]
    policy_height: int
    intrinsics: Intrinsics
    max_staleness_s: float = 0.1  # an image older than this at a policy tick is stale
    # (x, y, width, height) of the native frame the policy sees, resized to the policy size; None = the whole
    # frame. A region of interest keeps the pixels of a far scene (the table in the front view) that a resize of
    # the whole frame would average away.
    policy_roi: tuple[int, int, int, int] | None = None
    # A camera whose frames stay byte-identical at the policy's ticks for longer than this is frozen (a hung
    # driver republishing its last frame): no observation, the reason names the topic. None = not checked: a
    # simulated camera renders a still scene identically, a real sensor's noise changes every frame.
    max_frozen_s: float | None = None

    @property
    def obs_key(self) -> str:
        return f"{self.name}_image"

    def roi_fraction(self) -> tuple[float, float, float, float]:
        """The region of interest as fractions of the native frame (the whole frame: (0, 0, 1, 1)): what a policy
        depends on, whatever the camera's resolution."""
        if self.policy_roi is None:
            return 0.0, 0.0, 1.0, 1.0
        x, y, w, h = self.policy_roi
        return (round(x / self.width, 3), round(y / self.height, 3), round(w / self.width, 3),
                round(h / self.height, 3))

    def validate(self) -> None:
        _check_positive(self.fps, "fps")
        for key in ("width", "height", "policy_width", "policy_height"):
            _check_positive(getattr(self, key), key)
        _check_positive(self.max_staleness_s, "max_staleness_s")
        if self.max_frozen_s is not None:
            _check_positive(self.max_frozen_s, "max_frozen_s")
        if self.policy_roi is not None:
            if len(self.policy_roi) != 4:
                raise ConfigError("policy_roi", f"must be [x, y, width, height], got {list(self.policy_roi)}")
            x, y, w, h = self.policy_roi
            if x < 0 or y < 0 or w < 1 or h < 1 or x + w > self.width or y + h > self.height:
                raise ConfigError("policy_roi", f"[{x}, {y}, {w}, {h}] does not lie inside the {self.width}x"
                                  f"{self.height} frame")
        if self.transport == "compressed" and not self.topic.endswith("/compressed"):
            raise ConfigError("topic", f"a compressed camera topic must end in /compressed, got {self.topic!r}")


@dataclass(frozen=True)
class FieldSpec:
    """One block of the state vector or of the low-dim conditioning."""

    key: str  # the dataset's obs key, e.g. follower_joint_pos
    source: Source
    field: Literal["position", "velocity", "effort", "held"] = "position"  # held: hand_command_applied only
    joints: tuple[str, ...] = ()  # subset of the source's joints, in order; empty = all of them


def stream_read(f: FieldSpec) -> tuple[str, str]:
    """The recorded stream (source) and JointState field a state / low-dim field is computed from: its own, or for
    the derived tool pose (`follower_tool`) the follower's joint positions."""
    return ("follower", "position") if f.source == "follower_tool" else (f.source, f.field)


@dataclass(frozen=True)
class ConditioningSpec:
    """What the policy is conditioned on besides the state history."""

    low_dim: tuple[FieldSpec, ...] = ()
    cameras: tuple[str, ...] = ()  # names of cameras in CellSpec.cameras


@dataclass(frozen=True)
class WindowSpec:
    """Temporal windows on the policy grid (method.md): H, overlap o, execute K, observation window."""

    horizon: int = 16
    overlap: int = 2
    execute: int = 8
    obs_window: int = 2
    max_pad_before: int = 15  # states repeated before an episode's start (at most horizon - 1)
    max_pad_after: int = 15  # states repeated after an episode's end

    @property
    def shift(self) -> int:
        """d = H - o: how far the target window is shifted from the source window [steps]."""
        return self.horizon - self.overlap

    def validate(self) -> None:
        for key in ("horizon", "execute", "obs_window"):
            _check_positive(getattr(self, key), key)
        if self.overlap < 0:
            raise ConfigError("overlap", f"must be >= 0, got {self.overlap}")
        if self.overlap >= self.horizon:
            raise ConfigError("overlap", f"must be < horizon ({self.horizon}), got {self.overlap}")
        if self.execute > self.horizon - self.overlap:
            raise ConfigError(
                "execute",
                f"must be <= horizon - overlap = {self.horizon - self.overlap}, got {self.execute}",
            )
        for key in ("max_pad_before", "max_pad_after"):
            if getattr(self, key) < 0:
                raise ConfigError(key, f"must be >= 0, got {getattr(self, key)}")


@dataclass(frozen=True)
class ResampleSpec:
    """How multi-rate streams become the policy grid."""

    joints: Literal["interpolate", "asof"] = "interpolate"
    stamps: Literal["header", "receive"] = "header"
    max_joint_gap_s: float = 0.05  # a joint stream gap longer than this is a gap in the demo
    max_hand_staleness_s: float = 0.25  # hand state / applied command / scene state older than this at a tick is stale

    def validate(self) -> None:
        _check_positive(self.max_joint_gap_s, "max_joint_gap_s")
        _check_positive(self.max_hand_staleness_s, "max_hand_staleness_s")


@dataclass(frozen=True)
class TopicsSpec:
    action_chunk: str = "/tp/action_chunk"
    arbitration: str = "/tp/arbitration"
    set_mode: str = "/tp/set_mode"
    policy_status: str = "/tp/policy_status"  # the policy node's tick (tp_msgs/PolicyStatus): its liveness
    task_status: str = "/sim/task_status"  # the simulated cell's task check (tp_msgs/TaskStatus; sim only)


@dataclass(frozen=True)
class CellSpec:
    """The whole cell: the single source of truth for topics, joints, rates, images, state and windows."""

    name: str
    policy_rate_hz: float
    control_rate_hz: float
    follower: JointGroupSpec
    leader: JointGroupSpec
    hand: HandSpec
    cameras: tuple[CameraSpec, ...]
    state: tuple[FieldSpec, ...]
    conditioning: ConditioningSpec = field(default_factory=ConditioningSpec)
    windows: WindowSpec = field(default_factory=WindowSpec)
    resample: ResampleSpec = field(default_factory=ResampleSpec)
    topics: TopicsSpec = field(default_factory=TopicsSpec)
    description: str = ""
    # The simulator's true scene state (privileged: only a simulated cell's spec has it; names: sim.scene_state)
    scene: JointGroupSpec | None = None

    # ----------------------------------------------------------------- derived layout
    def camera(self, name: str) -> CameraSpec:
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise KeyError(f"cell spec {self.name!r} has no camera {name!r} (cameras: {[c.name for c in self.cameras]})")

    @property
    def privileged(self) -> bool:
        """True when the policy reads the simulator's true scene state (an observation no real cell has)."""
        return any(f.source == "scene" for f in tuple(self.state) + tuple(self.conditioning.low_dim))

    @property
    def observation_kind(self) -> str:
        """What the policy observes, for reports: 'cameras', 'privileged (state only)', 'privileged + cameras'."""
        if not self.privileged:
            return "cameras" if self.conditioning.cameras else "proprioception only"
        return "privileged + cameras" if self.conditioning.cameras else "privileged (state only)"

    @property
    def policy_period_s(self) -> float:
        return 1.0 / self.policy_rate_hz

    @property
    def policy_cameras(self) -> tuple[CameraSpec, ...]:
        """The cameras the policy is conditioned on, in conditioning order."""
        return tuple(self.camera(n) for n in self.conditioning.cameras)

    def source_joints(self, source: str) -> tuple[str, ...]:
        """Names of the columns a source provides."""
        if source == "follower":
            return self.follower.joints
        if source == "leader":
            return self.leader.joints
        if source == "hand":
            return self.hand.state.joints
        if source == "hand_command_applied":
            return HAND_COMMAND_COLUMNS
        if source == "follower_tool":
            return TOOL_POSE_COLUMNS
        if source == "scene":
            if self.scene is None:
                raise KeyError(f"cell spec {self.name!r} has no `scene` stream (the simulator's privileged scene "
                               "state; only a simulated cell's spec has one)")
            return self.scene.joints
        raise KeyError(source)

    def field_columns(self, spec: FieldSpec) -> tuple[str, ...]:
        """The columns a field takes from its source, in order."""
        return spec.joints or self.source_joints(spec.source)

    @property
    def state_names(self) -> tuple[str, ...]:
        """Names of the D columns of the state/action vector, e.g. wam_j1..wam_j7, spread/grasp velocity."""
        names = []
        for f in self.state:
            for col in self.field_columns(f):
                plain = f.field == "position" or f.source == "hand_command_applied"
                names.append(col if plain else f"{col}.{f.field}")
        return tuple(names)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def low_dim_dim(self) -> int:
        return sum(len(self.field_columns(f)) for f in self.conditioning.low_dim)

    # ----------------------------------------------------------------- validation
    def validate(self) -> None:
        _check_positive(self.policy_rate_hz, "policy_rate_hz")
        _check_positive(self.control_rate_hz, "control_rate_hz")
        names = [c.name for c in self.cameras]
        _check_unique(names, "cameras[].name")
        topics = [c.topic for c in self.cameras]
        _check_unique(topics, "cameras[].topic")
        if not self.state:
            raise ConfigError("state", "missing state fields: the state vector needs at least one field")
        keys = [f.key for f in self.state] + [f.key for f in self.conditioning.low_dim]
        _check_unique(keys, "state[].key / conditioning.low_dim[].key")
        for group, fields in (("state", self.state), ("conditioning.low_dim", self.conditioning.low_dim)):
            for i, f in enumerate(fields):
                if f.source == "scene" and self.scene is None:
                    raise ConfigError(f"{group}[{i}].source",
                                      "source 'scene' (the simulator's privileged scene state) needs a `scene` "
                                      "stream in the spec (scene: {topic, joints, rate_hz}); the real cell has none")
                available = self.source_joints(f.source)
                if f.source == "scene" and f.field != "position":
                    raise ConfigError(f"{group}[{i}].field", "the scene state only has field 'position'")
                if f.source == "hand_command_applied" and f.field not in ("velocity", "held"):
                    raise ConfigError(f"{group}[{i}].field", "hand_command_applied has fields 'velocity' (as "
                                      "applied) and 'held' (the last nonzero command, held)")
                if f.field == "held" and f.source != "hand_command_applied":
                    raise ConfigError(f"{group}[{i}].field", f"field 'held' is the hand command's only (source "
                                      f"hand_command_applied), not {f.source!r}'s")
                if f.source == "follower_tool" and (group == "state" or f.field != "position"):
                    raise ConfigError(f"{group}[{i}]", "follower_tool (the tool pose from the follower's encoders) "
                                      "is conditioning only (conditioning.low_dim) and has field 'position' only")
                missing = [j for j in f.joints if j not in available]
                if missing:
                    raise ConfigError(
                        f"{group}[{i}].joints",
                        f"joints {missing} are not in source {f.source!r} (it has {list(available)})",
                    )
                _check_unique(f.joints, f"{group}[{i}].joints")
        _check_unique(self.state_names, "state (resulting column names)")
        for i, cam in enumerate(self.conditioning.cameras):
            if cam not in names:
                raise ConfigError(f"conditioning.cameras[{i}]", f"unknown camera {cam!r} (cameras: {names})")
        _check_unique(self.conditioning.cameras, "conditioning.cameras")

    # ----------------------------------------------------------------- (de)serialisation
    def to_dict(self) -> dict:
        return to_dict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=False)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False)

    @classmethod
    def from_dict(cls, data: dict, source: str | None = None) -> "CellSpec":
        return from_dict(cls, data, source=source)

    @classmethod
    def from_json(cls, text: str, source: str | None = None) -> "CellSpec":
        return from_dict(cls, json.loads(text), source=source)

    def mismatch(self, other: "CellSpec") -> list[str]:
        """What differs between two specs in the parts a trained policy depends on (empty if compatible)."""
        problems = []
        if self.state_names != other.state_names:
            problems.append(f"state columns {list(self.state_names)} != {list(other.state_names)}")
        reads_a = [f"{f.source}.{f.field}" for f in self.state]
        reads_b = [f"{f.source}.{f.field}" for f in other.state]
        if reads_a != reads_b:  # same column names, different meaning (the hand command as applied or held)
            problems.append(f"state fields {reads_a} != {reads_b}")
        if self.conditioning.cameras != other.conditioning.cameras:
            problems.append(f"cameras {list(self.conditioning.cameras)} != {list(other.conditioning.cameras)}")
        for a, b in zip(self.policy_cameras, other.policy_cameras):
            if (a.policy_width, a.policy_height) != (b.policy_width, b.policy_height):
                problems.append(
                    f"camera {a.name} policy size {a.policy_width}x{a.policy_height} != "
                    f"{b.policy_width}x{b.policy_height}"
                )
            if a.roi_fraction() != b.roi_fraction():
                problems.append(f"camera {a.name} region of interest {a.policy_roi} of {a.width}x{a.height} != "
                                f"{b.policy_roi} of {b.width}x{b.height}")
        low_a = [(f.key, self.field_columns(f)) for f in self.conditioning.low_dim]
        low_b = [(f.key, other.field_columns(f)) for f in other.conditioning.low_dim]
        if low_a != low_b:
            problems.append(f"low-dim conditioning {low_a} != {low_b}")
        if self.privileged != other.privileged:
            problems.append(f"observation kind {self.observation_kind!r} != {other.observation_kind!r}")
        if self.policy_rate_hz != other.policy_rate_hz:
            problems.append(f"policy rate {self.policy_rate_hz} Hz != {other.policy_rate_hz} Hz")
        wa, wb = self.windows, other.windows
        for key in ("horizon", "overlap", "obs_window"):
            if getattr(wa, key) != getattr(wb, key):
                problems.append(f"windows.{key} {getattr(wa, key)} != {getattr(wb, key)}")
        return problems


def _check_positive(value: float, key: str) -> None:
    if not value > 0:
        raise ConfigError(key, f"must be > 0, got {value}")


def _check_unique(values, key: str) -> None:
    seen = set()
    for v in values:
        if v in seen:
            raise ConfigError(key, f"duplicate name {v!r}")
        seen.add(v)


BUILTIN_SPECS = ("cell_sim", "cell_sim_jpeg_held", "cell_real", "cell_sim_privileged", "cell_sim_privileged_relative")


def builtin_spec_path(name: str) -> Path:
    """Path of a spec shipped with the package (one of BUILTIN_SPECS)."""
    if name not in BUILTIN_SPECS:
        raise ConfigError("", f"unknown built-in cell spec {name!r} (built-in: {', '.join(BUILTIN_SPECS)})")
    return Path(str(resources.files("tp_wam_bridge") / "specs" / f"{name}.yaml"))


def load_cell_spec(path_or_name: str | Path = "cell_sim") -> CellSpec:
    """Load a cell spec from a YAML file, or a built-in one by name (BUILTIN_SPECS)."""
    text = str(path_or_name)
    path = builtin_spec_path(text) if text in BUILTIN_SPECS else Path(text)
    if not path.exists() and not path.suffix and len(path.parts) == 1:
        # A bare name is meant as a built-in spec (a typo like 'cell_reel'), not as a file in the current folder.
        raise ConfigError("", f"unknown built-in cell spec {text!r} (built-in: {', '.join(BUILTIN_SPECS)}); "
                              "or give the path of a cell spec YAML file")
    return from_dict(CellSpec, read_mapping(path), source=str(path))
