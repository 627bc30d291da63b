"""The resampler: the cell's multi-rate streams on the policy grid, one class for the live node and the converter.

Inputs (the cell spec says which ones the state and the conditioning need):
- follower / leader joint states (500 Hz): linearly interpolated at each tick, or taken as-of
  (`resample.joints`); `resample.max_joint_gap_s` is the longest stretch without a sample that may be bridged;
- hand joint states and applied hand commands: as-of, at most `resample.max_hand_staleness_s` old;
- camera frames: as-of, at most the camera's `max_staleness_s` old, cut to its region of interest and resized to
  its policy size by `resize_to_policy` (the one resize of the project); byte-identical at every tick for longer
  than its `max_frozen_s` (when the spec sets it) is a frozen camera, not ready.
Stamps are header stamps, or receive times (`resample.stamps: receive`).

The grid is absolute: tick k lies at k / policy_rate_hz on the stamp clock, so the policy node, the converter and
every bag share tick times, and a window is a run of consecutive ticks.

A tick's row is complete, or not ready (`NotReady` names the input, the reason and how old its data is). Rows are
separated by a break where a joint stream went silent for longer than `max_joint_gap_s` between two ticks. Both
modes treat incomplete rows and breaks alike: the converter ends a demo there, and the live history starts after
the newest one, padded by repeating its first row, the rule the training windows use at a demo's start
(method.md). So a window built live equals the window cut from the converted dataset at the same tick, given
the same messages.

Push mode (policy node, closed-loop evaluation): `push_*` each message as it arrives, then
`observation(t_s)` at a policy tick. `ready_time_s()` is the newest tick at which every input has arrived,
i.e. where the live observation equals the converter's. Whole-bag mode (converter): push every message of a
bag in log order and drain `rows()` (then `rows(flush=True)` at the end). Header stamps of different topics
arrive out of order; a tick is evaluated once every input has passed it (each stream's stamps are monotonic,
so that is exact), or once the other inputs are `max_reorder_s` ahead of it (an input that stopped).
Both modes keep bounded buffers: memory does not grow with the length of a recording.
"""

from __future__ import annotations

import hashlib
import math
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from tp_policy_node.data.images import resize_frames
from tp_policy_node.data.observation import Observation
from tp_wam_bridge.cell_spec import TOOL_POSE_COLUMNS, CameraSpec, CellSpec, stream_read
from tp_wam_bridge.model.wam import tool_pose_features
from tp_wam_bridge.msgs.convert import HandCommandData, JointSample

JOINT_SOURCES = ("follower", "leader", "hand", "scene")  # "scene": the sim's privileged true scene state
HAND_COMMAND = "hand_command_applied"
TOOL = "follower_tool"
_FIELDS = ("position", "velocity", "effort")
_HAND_COMMAND_FIELDS = ("velocity", "held")


def held_command(command: np.ndarray, held_before: np.ndarray) -> np.ndarray:
    """The hand command as a held button: each column's last nonzero value (`held_before` where it is 0).

    An operator presses close, the hand closes and stops on the mug, the command goes back to 0; later open, and
    0 again. As an action that is a pulse, and where the demos differ in when the button was pressed, a
    regression toward their mean (a flow from a point source at one observation) blurs the pulse into a low bump
    that never reaches the press's level: measured on cameras-only `place`, chunks held -0.3..-0.7 rad/s where
    the press was -1.5, snapping kept them at 0 and the hand never let go (docs/results.md). Held, the command is
    a step (0 -> close -> open), whose mean over the press times still crosses the midpoint between two levels,
    at the median press, as a gripper's open/close action does in Robomimic and Diffusion Policy. A policy on
    this field commands the level in every row; the hand stalls on the object or at its range as under a press.
    """
    return np.where(command != 0.0, command, held_before)


# A tick within this fraction of a period of a time counts as that time's tick (float stamps at epoch).
_TICK_SNAP = 1e-4


# ----------------------------------------------------------------------------------------- images
def resize_to_policy(rgb: np.ndarray, camera: CameraSpec) -> np.ndarray:
    """An RGB frame at the camera's policy size (policy_width x policy_height), uint8 (h, w, 3): its region of
    interest (`policy_roi`, native pixels) cut out first when the spec has one.

    One frame through `tp_policy_node.data.images.resize_frames` (OpenCV area interpolation), the resize the
    training windows use, so a frame resized live equals one resized by the converter or the trainer.
    """
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"camera {camera.name}: expected a uint8 (H, W, 3) RGB frame, got {rgb.dtype} {rgb.shape}")
    if camera.policy_roi is not None:
        rgb = rgb[region_of_interest(camera, rgb.shape[1], rgb.shape[0])]
    return resize_frames(rgb[None], (camera.policy_height, camera.policy_width))[0]


def region_of_interest(camera: CameraSpec, width: int, height: int) -> tuple[slice, slice]:
    """(rows, cols) of the camera's `policy_roi` in a `width` x `height` frame: the region is given in the native
    size's pixels and scaled with the frame (a stream at another resolution sees the same part of the view)."""
    x, y, w, h = camera.policy_roi
    sx, sy = width / camera.width, height / camera.height
    left, top = int(round(x * sx)), int(round(y * sy))
    right, bottom = max(left + 1, int(round((x + w) * sx))), max(top + 1, int(round((y + h) * sy)))
    return slice(top, bottom), slice(left, right)


FrameSource = np.ndarray | Callable[[], np.ndarray]


class _Frame:
    """A camera frame, decoded and resized on first use only (the converter skips most of a 30 FPS stream)."""

    __slots__ = ("_source", "_rgb")

    def __init__(self, source: FrameSource):
        self._source = source
        self._rgb: np.ndarray | None = None

    def policy_rgb(self, camera: CameraSpec) -> np.ndarray:
        if self._rgb is None:
            raw = self._source() if callable(self._source) else self._source
            self._rgb = resize_to_policy(raw, camera)
            self._source = None  # drop the full-size frame / the serialized message
        return self._rgb


# ----------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class NotReady:
    """A tick whose row cannot be built: which input, why, and how old that input's newest data is."""

    stamp_s: float
    input: str  # 'follower', 'leader', 'hand', 'scene', 'hand_command_applied' or 'camera <name>'
    topic: str
    reason: str
    age_s: float | None = None  # tick time minus the newest usable sample's stamp; None if there is none
    tick: int | None = None

    def __str__(self) -> str:
        return f"not ready at t={self.stamp_s:.3f} s: {self.input} ({self.topic}): {self.reason}"


@dataclass(frozen=True)
class Rejected:
    """A pushed message that was not buffered (the stream goes on without it)."""

    input: str
    topic: str
    stamp_s: float
    kind: Literal["duplicate", "backwards", "not_finite", "incomplete"]
    reason: str

    def __str__(self) -> str:
        return f"{self.input} ({self.topic}) message at t={self.stamp_s:.6f} s rejected: {self.reason}"


@dataclass(frozen=True)
class GridRow:
    """The values at one tick of the policy grid: what the converter writes and the live history is made of."""

    tick: int
    stamp_s: float
    state: np.ndarray  # (D,) the state/action vector s_t
    low_dim: np.ndarray  # (L,) low-dim conditioning
    images: dict[str, np.ndarray] = field(default_factory=dict, repr=False)  # camera -> (h, w, 3) uint8
    break_before: bool = False  # a joint stream gap longer than the tolerance lies since the previous tick
    break_reason: str = ""  # which stream, how long


@dataclass(frozen=True)
class _Miss:
    reason: str
    age_s: float | None


# ----------------------------------------------------------------------------------------- buffers
class _Series:
    """Stamps (n,) and value rows (n, C) in a growable ring, oldest first; amortised O(1) append and prune."""

    def __init__(self, columns: int):
        self._t = np.empty(256)
        self._v = np.empty((256, columns))
        self._lo = 0
        self._hi = 0

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def times(self) -> np.ndarray:
        return self._t[self._lo : self._hi]

    @property
    def values(self) -> np.ndarray:
        return self._v[self._lo : self._hi]

    @property
    def newest(self) -> float | None:
        return float(self._t[self._hi - 1]) if self._hi > self._lo else None

    def append(self, t: np.ndarray, v: np.ndarray) -> None:
        n = len(t)
        if self._hi + n > len(self._t):
            keep = self._hi - self._lo
            cap = max(len(self._t), 2 * (keep + n))
            t_new, v_new = np.empty(cap), np.empty((cap, self._v.shape[1]))
            t_new[:keep], v_new[:keep] = self.times, self.values
            self._t, self._v, self._lo, self._hi = t_new, v_new, 0, keep
        self._t[self._hi : self._hi + n] = t
        self._v[self._hi : self._hi + n] = v
        self._hi += n

    def prune(self, t_keep: float) -> None:
        """Forget samples older than the newest one at or before `t_keep` (which as-of needs)."""
        i = int(np.searchsorted(self.times, t_keep, side="right")) - 1
        if i > 0:
            self._lo += i


class _FrameSeries:
    def __init__(self):
        self.frames: deque[tuple[float, _Frame]] = deque()

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def newest(self) -> float | None:
        return self.frames[-1][0] if self.frames else None

    def asof(self, t: float) -> tuple[float, _Frame] | None:
        for stamp, frame in reversed(self.frames):
            if stamp <= t:
                return stamp, frame
        return None

    def first_after(self, t: float) -> float | None:
        for stamp, _ in self.frames:
            if stamp >= t:
                return stamp
        return None

    def prune(self, t_keep: float) -> None:
        while len(self.frames) > 1 and self.frames[1][0] <= t_keep:
            self.frames.popleft()


# ----------------------------------------------------------------------------------------- inputs
class _Input:
    """Common bookkeeping of one input stream: its name, topic, first stamp and order checks."""

    name: str
    topic: str
    first_s: float | None = None

    def newest(self) -> float | None:
        raise NotImplementedError

    def first_after(self, t: float) -> float | None:
        raise NotImplementedError

    def prune(self, t_keep: float) -> None:
        raise NotImplementedError

    def order_problem(self, stamp: float, newest: float | None) -> tuple[str, str] | None:
        if newest is None or stamp > newest:
            return None
        if stamp == newest:
            return "duplicate", f"duplicated stamp (same as the previous message, t={newest:.6f} s)"
        return "backwards", f"stamp goes back {newest - stamp:.6f} s (previous message t={newest:.6f} s)"


class _SeriesInput(_Input):
    """A joint-state stream (some fields of all its joints) or the applied hand command, read at ticks."""

    def __init__(self, name: str, topic: str, columns: int, mode: str, tolerance_s: float, breaks: bool):
        self.name, self.topic = name, topic
        self.series = _Series(columns)
        self.mode = mode  # 'interpolate' or 'asof'
        self.tolerance_s = tolerance_s
        self.breaks = breaks  # a gap between two ticks longer than the tolerance breaks the row sequence
        self.held: np.ndarray | None = None  # the hand command's latch (held_command); None for other streams

    def newest(self) -> float | None:
        return self.series.newest

    def first_after(self, t: float) -> float | None:
        times = self.series.times
        i = int(np.searchsorted(times, t, side="left"))
        return float(times[i]) if i < len(times) else None

    def prune(self, t_keep: float) -> None:
        self.series.prune(t_keep)

    def at(self, t: float) -> np.ndarray | _Miss:
        times = self.series.times
        n = len(times)
        i = int(np.searchsorted(times, t, side="right")) - 1
        if i < 0:
            if n:
                return _Miss(f"no sample at or before the tick (first sample {times[0] - t:.3f} s later)", None)
            return _Miss("no sample yet", None)
        age = t - float(times[i])
        if age > self.tolerance_s:
            return _Miss(f"stale: newest sample {age:.3f} s old (tolerance {self.tolerance_s:.3f} s)", age)
        values = self.series.values
        if self.mode == "asof" or age == 0.0:
            return values[i].copy()
        if i + 1 >= n:
            return _Miss(f"waiting for a sample after the tick (newest is {age:.3f} s before it)", age)
        span = float(times[i + 1]) - float(times[i])
        if span > self.tolerance_s:
            return _Miss(
                f"gap: no sample for {span:.3f} s (t={times[i]:.3f}..{times[i + 1]:.3f} s, "
                f"tolerance {self.tolerance_s:.3f} s)",
                age,
            )
        w = age / span
        return values[i] + w * (values[i + 1] - values[i])

    def max_gap(self, t0: float, t1: float) -> float:
        """Longest stretch without a sample between ticks t0 < t1 (counting the samples bracketing them)."""
        times = self.series.times
        lo = max(int(np.searchsorted(times, t0, side="right")) - 1, 0)
        hi = min(int(np.searchsorted(times, t1, side="left")) + 1, len(times))
        if hi - lo < 2:
            return 0.0
        return float(np.max(np.diff(times[lo:hi])))


class _CameraInput(_Input):
    def __init__(self, camera: CameraSpec):
        self.camera = camera
        self.name, self.topic = f"camera {camera.name}", camera.topic
        self.frames = _FrameSeries()
        # frozen check: the digest of the last tick's frame, since when it has not changed, and that tick
        self._digest: bytes | None = None
        self._same_since: float | None = None
        self._last_tick: float | None = None

    def newest(self) -> float | None:
        return self.frames.newest

    def first_after(self, t: float) -> float | None:
        return self.frames.first_after(t)

    def prune(self, t_keep: float) -> None:
        self.frames.prune(t_keep)

    def at(self, t: float) -> _Frame | _Miss:
        hit = self.frames.asof(t)
        if hit is None:
            return _Miss("no frame at or before the tick" if self.frames.frames else "no frame yet", None)
        stamp, frame = hit
        age = t - stamp
        tol = self.camera.max_staleness_s
        if age > tol:
            return _Miss(f"stale: newest frame {age:.3f} s old (tolerance {tol:.3f} s)", age)
        frozen_s = self.frozen_for(t, frame)
        if frozen_s is not None:
            return _Miss(f"frozen: the same frame at every tick for {frozen_s:.2f} s (tolerance "
                         f"{self.camera.max_frozen_s:.2f} s)", age)
        return frame

    def frozen_for(self, t: float, frame: _Frame) -> float | None:
        """How long the frames at the ticks up to `t` have been byte-identical, when longer than the camera's
        `max_frozen_s` (else None; always None when the spec does not check)."""
        limit = self.camera.max_frozen_s
        if limit is None:
            return None
        if self._last_tick is not None and t <= self._last_tick:
            return None  # a tick asked again (or an older one): judged when it came first
        digest = hashlib.blake2b(frame.policy_rgb(self.camera).tobytes(), digest_size=16).digest()
        if digest != self._digest:
            self._digest, self._same_since = digest, t
        self._last_tick = t
        still_s = t - self._same_since
        return still_s if still_s > limit else None


@dataclass(frozen=True)
class _FieldRead:
    """Where one state / low-dim field comes from: an input and the columns of its value vector (and, for a
    derived field, the function of those columns it is)."""

    input: str
    columns: np.ndarray
    derive: Callable[[np.ndarray], np.ndarray] | None = None

    def value(self, values: dict[str, np.ndarray]) -> np.ndarray:
        v = values[self.input][self.columns]
        return v if self.derive is None else self.derive(v)


# ----------------------------------------------------------------------------------------- the resampler
class Resampler:
    """Multi-rate streams -> rows on the policy grid, pushed message by message (see the module docstring)."""

    def __init__(self, spec: CellSpec, max_reorder_s: float = 1.0, retention_s: float | None = None):
        self.spec = spec
        self.options = spec.resample
        self.rate_hz = float(spec.policy_rate_hz)
        self.period_s = 1.0 / self.rate_hz
        self.max_reorder_s = float(max_reorder_s)
        w = spec.windows
        tolerances = [self.options.max_joint_gap_s, self.options.max_hand_staleness_s] + [
            c.max_staleness_s for c in spec.policy_cameras
        ]
        history_s = (max(w.horizon, w.obs_window) + 1) * self.period_s
        # Live: the whole history window must stay buffered; whole-bag: ticks lag the newest data by <= max_reorder_s.
        self.retention_s = retention_s if retention_s is not None else (
            max(history_s, self.max_reorder_s + 2 * self.period_s) + max(tolerances) + 1.0
        )
        self._inputs: dict[str, _Input] = {}
        self._source_fields: dict[str, list[str]] = {}
        self._build_series_inputs()
        self._state_reads = [self._read(f) for f in spec.state]
        self._low_reads = [self._read(f) for f in spec.conditioning.low_dim]
        self._cameras: dict[str, _CameraInput] = {}
        for cam in spec.policy_cameras:
            self._cameras[cam.name] = self._inputs[f"camera {cam.name}"] = _CameraInput(cam)
        self._next_tick: int | None = None
        self.skipped_ticks = 0  # whole-bag mode: ticks jumped over where no input had data at all

    def _build_series_inputs(self) -> None:
        """One input per source the spec reads; its value vector holds every field read from it, field-major."""
        needed: dict[str, set[str]] = {}
        for f in tuple(self.spec.state) + tuple(self.spec.conditioning.low_dim):
            src, fld = stream_read(f)
            needed.setdefault(src, set()).add(fld)
        o = self.options
        for src, fields in needed.items():
            n = len(self.spec.source_joints(src))
            if src == HAND_COMMAND:
                self._source_fields[src] = [x for x in _HAND_COMMAND_FIELDS if x in fields]
                inp = _SeriesInput(src, self.spec.hand.applied_topic, n * len(self._source_fields[src]), "asof",
                                   o.max_hand_staleness_s, False)
                inp.held = np.zeros(n)  # no button pressed yet
            else:
                ordered = [x for x in _FIELDS if x in fields]
                self._source_fields[src] = ordered
                columns = n * len(ordered)
                if src in ("hand", "scene"):
                    # 25-50 Hz streams: the newest sample at or before the tick, as the hand's.
                    topic = self.spec.hand.state.topic if src == "hand" else self.spec.scene.topic
                    inp = _SeriesInput(src, topic, columns, "asof", o.max_hand_staleness_s, False)
                else:
                    topic = getattr(self.spec, src).topic
                    inp = _SeriesInput(src, topic, columns, o.joints, o.max_joint_gap_s, True)
            self._inputs[src] = inp

    def _read(self, f) -> _FieldRead:
        if f.source == TOOL:  # the tool pose: forward kinematics of the follower's resampled joint positions
            joints = self.spec.follower.joints
            base = self._source_fields["follower"].index("position") * len(joints)
            keep = [TOOL_POSE_COLUMNS.index(c) for c in self.spec.field_columns(f)]
            return _FieldRead("follower", np.arange(base, base + len(joints), dtype=np.intp),
                              lambda q, keep=keep: tool_pose_features(q)[keep])
        all_cols = self.spec.source_joints(f.source)
        base = self._source_fields[f.source].index(f.field) * len(all_cols)
        cols = [base + all_cols.index(c) for c in self.spec.field_columns(f)]
        return _FieldRead(f.source, np.array(cols, dtype=np.intp))

    # ------------------------------------------------------------------------------------- grid
    def tick_time(self, tick: int) -> float:
        """Time of tick `tick` [s] on the stamp clock."""
        return tick / self.rate_hz

    def tick_of(self, t_s: float) -> int:
        """The newest tick at or before `t_s` (a time within 1e-4 periods of a tick counts as that tick)."""
        x = t_s * self.rate_hz
        k = round(x)
        return int(k) if abs(x - k) < _TICK_SNAP else math.floor(x)

    def _tick_ceil(self, t_s: float) -> int:
        return math.ceil(t_s * self.rate_hz - _TICK_SNAP)

    @property
    def inputs(self) -> dict[str, str]:
        """Input name -> topic, for every input the spec needs."""
        return {name: inp.topic for name, inp in self._inputs.items()}

    def newest_stamps(self) -> dict[str, float | None]:
        return {name: inp.newest() for name, inp in self._inputs.items()}

    def ready_time_s(self) -> float | None:
        """The newest tick at which every input has data at or after it (None before all have data).

        An observation there is final: later messages cannot change it, and it equals what the converter
        writes for that tick.
        """
        newest = [inp.newest() for inp in self._inputs.values()]
        if any(n is None for n in newest):
            return None
        return self.tick_time(self.tick_of(min(newest)))

    # ------------------------------------------------------------------------------------- push
    def _stamp(self, header_s: float, receive_time_s: float | None, name: str) -> float:
        if self.options.stamps == "receive":
            if receive_time_s is None:
                raise ValueError(f"{name}: the cell spec resamples on receive times; pass receive_time_s")
            return float(receive_time_s)
        return float(header_s)

    def push_joint_state(
        self, source: str, sample: JointSample, receive_time_s: float | None = None
    ) -> Rejected | None:
        """Buffer one JointState of `source` ('follower', 'leader', 'hand', 'scene'), reduced to the spec's joints
        in order (`tp_wam_bridge.msgs.convert.joint_state_to_arrays(msg, spec.source_joints(source))`)."""
        if source not in JOINT_SOURCES:
            raise ValueError(f"unknown joint-state source {source!r} (one of {JOINT_SOURCES})")
        if source not in self._inputs:
            return None  # the spec does not read this stream
        expected = self.spec.source_joints(source)
        if tuple(sample.names) != tuple(expected):
            raise ValueError(f"{source} sample has joints {list(sample.names)}, the cell spec needs {list(expected)}")
        rec = None if receive_time_s is None else np.array([receive_time_s])
        values = {x: getattr(sample, x) for x in _FIELDS}
        out = self.push_joint_states(
            source,
            np.array([sample.stamp_s]),
            **{x: None if v is None else np.asarray(v, dtype=np.float64).reshape(1, -1) for x, v in values.items()},
            receive_times_s=rec,
        )
        return out[0] if out else None

    def push_joint_states(
        self,
        source: str,
        stamps_s: np.ndarray,
        position: np.ndarray,
        velocity: np.ndarray | None = None,
        effort: np.ndarray | None = None,
        receive_times_s: np.ndarray | None = None,
    ) -> list[Rejected]:
        """Buffer n JointStates of `source` at once: stamps (n,), arrays (n, J) in the spec's joint order.

        Messages out of stamp order, duplicated, carrying NaN/Inf or lacking a field the spec reads are rejected
        (returned), the others buffered.
        """
        if source not in JOINT_SOURCES:
            raise ValueError(f"unknown joint-state source {source!r} (one of {JOINT_SOURCES})")
        if source not in self._inputs:
            return []
        inp = self._inputs[source]
        header = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        n = header.size
        if self.options.stamps == "receive":
            if receive_times_s is None:
                raise ValueError(f"{source}: the cell spec resamples on receive times; pass receive_times_s")
            t = np.asarray(receive_times_s, dtype=np.float64).reshape(-1)
        else:
            t = header
        arrays = {"position": position, "velocity": velocity, "effort": effort}
        blocks = []
        rejected: list[Rejected] = []
        for x in self._source_fields[source]:
            arr = arrays[x]
            if arr is None:
                return [Rejected(inp.name, inp.topic, float(s), "incomplete", f"carries no {x} values") for s in t]
            blocks.append(np.asarray(arr, dtype=np.float64).reshape(n, -1))
        values = blocks[0] if len(blocks) == 1 else np.concatenate(blocks, axis=1)
        finite = np.all(np.isfinite(values), axis=1)
        newest = inp.newest()
        # Fast path: everything in order and finite (the normal case), checked vectorised.
        if finite.all() and (newest is None or t[0] > newest) and (n < 2 or np.all(np.diff(t) > 0)):
            keep = slice(None)
        else:
            mask = np.zeros(n, dtype=bool)
            for i in range(n):
                problem = inp.order_problem(float(t[i]), newest)
                if problem is None and not finite[i]:
                    problem = ("not_finite", "joint values are NaN or Inf")
                if problem is not None:
                    rejected.append(Rejected(inp.name, inp.topic, float(t[i]), problem[0], problem[1]))
                else:
                    mask[i] = True
                    newest = float(t[i])
            keep = mask
        t_keep = t[keep]
        if len(t_keep):
            self._accept(inp, float(t_keep[0]))
            inp.series.append(t_keep, values[keep])
            inp.series.prune(float(t_keep[-1]) - self.retention_s)
        return rejected

    def push_hand_command_applied(self, cmd: HandCommandData, receive_time_s: float | None = None) -> Rejected | None:
        """Buffer the hand command the bridge applied (tp_msgs/HandCommand on the applied topic)."""
        inp = self._inputs.get(HAND_COMMAND)
        if inp is None:
            return None
        t = self._stamp(cmd.stamp_s, receive_time_s, inp.name)
        value = cmd.as_array()
        problem = inp.order_problem(t, inp.newest())
        if problem is None and not np.all(np.isfinite(value)):
            problem = ("not_finite", "hand command is NaN or Inf")
        if problem is not None:
            return Rejected(inp.name, inp.topic, t, problem[0], problem[1])
        self._accept(inp, t)
        inp.held = held_command(value, inp.held)
        row = np.concatenate([{"velocity": value, "held": inp.held}[f] for f in self._source_fields[HAND_COMMAND]])
        inp.series.append(np.array([t]), row.reshape(1, -1))
        inp.series.prune(t - self.retention_s)
        return None

    def push_image(
        self, camera: str, stamp_s: float, rgb: FrameSource, receive_time_s: float | None = None
    ) -> Rejected | None:
        """Buffer one frame of `camera`: a uint8 RGB array at any size, or a callable returning one.

        The frame is resized to the camera's policy size when a tick first uses it (a callable is only called
        then, so undecoded frames cost nothing).
        """
        inp = self._cameras.get(camera)
        if inp is None:
            if camera not in [c.name for c in self.spec.cameras]:
                raise ValueError(f"unknown camera {camera!r} (cameras: {[c.name for c in self.spec.cameras]})")
            return None  # a camera the policy is not conditioned on
        t = self._stamp(stamp_s, receive_time_s, inp.name)
        problem = inp.order_problem(t, inp.newest())
        if problem is not None:
            return Rejected(inp.name, inp.topic, t, problem[0], problem[1])
        self._accept(inp, t)
        inp.frames.frames.append((t, _Frame(rgb)))
        inp.frames.prune(t - self.retention_s)
        return None

    def _accept(self, inp: _Input, t: float) -> None:
        if inp.first_s is None:
            inp.first_s = t

    def reset(self) -> None:
        """Forget every buffered message (e.g. after a mode change the history must not reach across).

        The hand command's latch (held_command) is kept: the last press still holds the hand where it is."""
        hand = self._inputs.get(HAND_COMMAND)
        held = None if hand is None else hand.held
        self.__init__(self.spec, self.max_reorder_s, self.retention_s)
        if held is not None:
            self._inputs[HAND_COMMAND].held = held

    # ------------------------------------------------------------------------------------- rows
    def row(self, tick: int, images: bool = True) -> GridRow | NotReady:
        """The row at `tick` from the buffered messages (images decoded and the low-dim conditioning, e.g. the
        tool pose's kinematics, computed only if `images`: the observation window's rows, not the older state
        history's)."""
        t = self.tick_time(tick)
        values: dict[str, np.ndarray] = {}
        frames: dict[str, _Frame] = {}
        for name, inp in self._inputs.items():
            got = inp.at(t)
            if isinstance(got, _Miss):
                return NotReady(t, name, inp.topic, got.reason, got.age_s, tick)
            if isinstance(inp, _CameraInput):
                frames[inp.camera.name] = got
            else:
                values[name] = got
        state = np.concatenate([r.value(values) for r in self._state_reads])
        low = [r.value(values) for r in self._low_reads] if images else []
        low_dim = np.concatenate(low) if low else np.zeros(0)
        t_prev = self.tick_time(tick - 1)
        brk = ""
        for inp in self._inputs.values():
            if isinstance(inp, _SeriesInput) and inp.breaks:
                gap = inp.max_gap(t_prev, t)
                if gap > inp.tolerance_s:
                    brk = f"{inp.name} ({inp.topic}): no sample for {gap:.3f} s (tolerance {inp.tolerance_s:.3f} s)"
                    break
        imgs = {name: frames[name].policy_rgb(self._cameras[name].camera) for name in frames} if images else {}
        return GridRow(tick, t, state, low_dim, imgs, bool(brk), brk)

    def observation(self, t_s: float) -> Observation | NotReady:
        """The policy input at the newest tick at or before `t_s`, or why it cannot be built.

        state_history (H, D): the rows of the last H ticks ending at that tick; rows before the newest
        incomplete row or break are replaced by the first row after it (edge padding, as in training).
        low_dim (To, L) and images {camera: (To, h, w, 3)} cover the last To ticks, padded the same way.
        """
        tick = self.tick_of(t_s)
        w = self.spec.windows
        horizon, to = w.horizon, w.obs_window
        newest = self.row(tick, images=True)
        if isinstance(newest, NotReady):
            return newest
        rows = [newest]  # newest first
        for j in range(1, max(horizon, to)):
            if rows[-1].break_before:
                break
            r = self.row(tick - j, images=j < to)
            if isinstance(r, NotReady):
                break
            rows.append(r)
        rows.reverse()
        first = rows[0]
        span = max(horizon, to)
        padded = [first] * (span - len(rows)) + rows
        state_history = np.stack([r.state for r in padded[span - horizon :]])
        obs_rows = padded[span - to :]
        low_dim = np.stack([r.low_dim for r in obs_rows])
        images = {name: np.stack([r.images[name] for r in obs_rows]) for name in self._cameras}
        return Observation(stamp_s=newest.stamp_s, state_history=state_history, low_dim=low_dim, images=images)

    # ------------------------------------------------------------------------------------- whole-bag mode
    def rows(self, flush: bool = False) -> Iterator[GridRow | NotReady]:
        """Whole-bag mode: every tick that no later message can change, in order, once each.

        Ticks start at the first tick at or after the earliest stamp of any input. With `flush` (end of the
        bag) every remaining tick up to the newest stamp is evaluated. Buffers are pruned as ticks pass.
        """
        inputs = list(self._inputs.values())
        if self._next_tick is None:
            firsts = [inp.first_s for inp in inputs if inp.first_s is not None]
            if not firsts:
                return
            self._next_tick = self._tick_ceil(min(firsts))
        while True:
            newest = [inp.newest() for inp in inputs]
            known = [n for n in newest if n is not None]
            if not known:
                return
            t = self.tick_time(self._next_tick)
            front = max(known)
            if flush:
                if t > front:
                    return
            elif not (all(n is not None and n >= t for n in newest) or front - t > self.max_reorder_s):
                return
            row = self.row(self._next_tick, images=True)
            yield row
            self._next_tick += 1
            if isinstance(row, NotReady):
                # Without new data an incomplete row stays incomplete: jump to the next data of any input.
                upcoming = [u for u in (inp.first_after(t + 1e-9) for inp in inputs) if u is not None]
                if upcoming:
                    jump = self.tick_of(min(upcoming)) - self._next_tick
                    if jump > 0:
                        self.skipped_ticks += jump
                        self._next_tick += jump
            keep = self.tick_time(self._next_tick - 1)
            for inp in inputs:
                inp.prune(keep)

    def buffered(self) -> dict[str, int]:
        """Messages currently buffered per input (to check that memory stays bounded)."""
        out = {}
        for name, inp in self._inputs.items():
            out[name] = len(inp.frames) if isinstance(inp, _CameraInput) else len(inp.series)
        return out
