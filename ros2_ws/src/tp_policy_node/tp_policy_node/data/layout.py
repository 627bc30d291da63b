"""What a policy reads from a dataset: the state keys, low-dim conditioning keys, cameras and windows.

Our dataset files carry a `CellSpec`, from which the layout follows (`DataLayout.from_spec`). A genuine
Robomimic file carries no spec, so a `RobomimicKeys` config names the obs keys that form the state vector, the
low-dim keys and the camera keys, and the sizes are read from the file (`DataLayout.from_robomimic`). A state
(or low-dim) key may also name columns of the demo's `actions` by index range, `actions[7:8]`: in many such
files the commanded gripper lives only in `actions`, while `obs/` holds the measured finger opening.
`observation_at` and the training windows accept either a CellSpec or a DataLayout.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from tp_policy_node.data.dataset_file import DatasetError, action_range
from tp_wam_bridge.cell_spec import CellSpec, WindowSpec
from tp_wam_bridge.config_io import ConfigError, from_dict, to_dict


@dataclass(frozen=True)
class CameraLayout:
    name: str
    obs_key: str
    height: int  # the policy image size stored in the dataset [pixels]
    width: int


@dataclass(frozen=True)
class DataLayout:
    state_keys: tuple[str, ...]
    state_names: tuple[str, ...]
    low_dim_keys: tuple[str, ...]
    low_dim_names: tuple[str, ...]
    cameras: tuple[CameraLayout, ...]
    windows: WindowSpec
    rate_hz: float

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def low_dim_dim(self) -> int:
        return len(self.low_dim_names)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @classmethod
    def from_spec(cls, spec: CellSpec) -> "DataLayout":
        low_names = tuple(
            f"{f.key}.{col}" for f in spec.conditioning.low_dim for col in spec.field_columns(f)
        )
        return cls(
            state_keys=tuple(f.key for f in spec.state),
            state_names=tuple(spec.state_names),
            low_dim_keys=tuple(f.key for f in spec.conditioning.low_dim),
            low_dim_names=low_names,
            cameras=tuple(
                CameraLayout(c.name, c.obs_key, c.policy_height, c.policy_width) for c in spec.policy_cameras
            ),
            windows=spec.windows,
            rate_hz=float(spec.policy_rate_hz),
        )

    @classmethod
    def from_robomimic(cls, keys: "RobomimicKeys", dataset) -> "DataLayout":
        """Layout of a Robomimic file (`DatasetFile`), with the dimensions read from its first demo."""
        first = dataset.demo_names[0]
        available = dataset.obs_keys(first)
        wanted = list(keys.state_keys) + list(keys.low_dim_keys) + list(keys.camera_keys)
        missing = [k for k in wanted if k not in available and action_range(k) is None]
        if missing:
            raise ConfigError("robomimic", f"{dataset.path}: obs keys {missing} not in the file (it has {available}; "
                                           "columns of the actions are named like 'actions[7:8]')")
        for k in keys.camera_keys:
            if action_range(k) is not None:
                raise ConfigError("robomimic.camera_keys", f"{k!r} names action columns, not an image stream")
        try:
            demo = dataset.load_demo(first, wanted)
        except DatasetError as exc:
            raise ConfigError("robomimic", str(exc)) from None

        def names(key_list):
            out = []
            for k in key_list:
                width = int(demo.obs[k].reshape(len(demo), -1).shape[1])
                rng = action_range(k)
                if rng is not None:
                    out += [f"actions.{(rng[0] or 0) + i}" for i in range(width)]
                else:
                    out += [f"{k}.{i}" for i in range(width)]
            return tuple(out)

        cams = []
        for k in keys.camera_keys:
            arr = demo.obs[k]
            if arr.ndim != 4 or arr.shape[-1] != 3:
                raise ConfigError("robomimic.camera_keys", f"{k!r} is not an (T, h, w, 3) image stream: {arr.shape}")
            cams.append(CameraLayout(k.removesuffix("_image"), k, int(arr.shape[1]), int(arr.shape[2])))
        if not keys.state_keys:
            raise ConfigError("robomimic.state_keys", "name at least one obs key forming the state vector")
        return cls(
            state_keys=tuple(keys.state_keys),
            state_names=names(keys.state_keys),
            low_dim_keys=tuple(keys.low_dim_keys),
            low_dim_names=names(keys.low_dim_keys),
            cameras=tuple(cams),
            windows=keys.windows,
            rate_hz=float(dataset.rate_hz or keys.rate_hz),
        )

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str | None = None) -> "DataLayout":
        return from_dict(cls, data, source=source)

    def mismatch(self, other: "DataLayout") -> list[str]:
        """What differs in the parts a trained policy depends on (empty if compatible)."""
        problems = []
        if self.state_names != other.state_names:
            problems.append(f"state columns {list(self.state_names)} != {list(other.state_names)} "
                            f"(D = {self.state_dim} vs {other.state_dim})")
        if self.low_dim_names != other.low_dim_names:
            problems.append(f"low-dim conditioning {list(self.low_dim_names)} != {list(other.low_dim_names)}")
        mine = [(c.name, c.height, c.width) for c in self.cameras]
        theirs = [(c.name, c.height, c.width) for c in other.cameras]
        if mine != theirs:
            problems.append(f"cameras (name, h, w) {mine} != {theirs}")
        for key in ("horizon", "overlap", "obs_window"):
            a, b = getattr(self.windows, key), getattr(other.windows, key)
            if a != b:
                problems.append(f"windows.{key} {a} != {b}")
        if self.rate_hz != other.rate_hz:
            problems.append(f"rate {self.rate_hz} Hz != {other.rate_hz} Hz")
        return problems


@dataclass(frozen=True)
class RobomimicKeys:
    """Which obs keys of a Robomimic file form the state, the low-dim conditioning and the cameras.

    Temporal Policy needs state and action in one representation, e.g. state_keys = [robot0_joint_pos,
    robot0_gripper_qpos]; camera keys like agentview_image, robot0_eye_in_hand_image. A state or low-dim key
    'actions[a:b]' takes columns a..b-1 of the demo's `actions` (e.g. state_keys = [robot0_joint_pos,
    'actions[7:8]'] where the commanded gripper is action column 7), without copying the file.
    """

    state_keys: tuple[str, ...] = ()
    low_dim_keys: tuple[str, ...] = ()
    camera_keys: tuple[str, ...] = ()
    rate_hz: float = 20.0  # Robomimic's control rate, used when the file has no rate_hz attribute
    windows: WindowSpec = field(default_factory=WindowSpec)


def as_layout(spec_or_layout: CellSpec | DataLayout) -> DataLayout:
    if isinstance(spec_or_layout, DataLayout):
        return spec_or_layout
    if isinstance(spec_or_layout, CellSpec):
        return DataLayout.from_spec(spec_or_layout)
    raise TypeError(f"expected a CellSpec or DataLayout, got {type(spec_or_layout).__name__}")
