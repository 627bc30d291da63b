"""What a recorded bag holds, measured, and whether it satisfies a cell spec (tools/inspect_bag.py, the converter).

Per topic: message type, count, measured rate, stamp span, the longest interval and the intervals longer than
the spec's tolerance for that stream, duplicated and backwards stamps, NaN / Inf values per joint (every
JointState and HandCommand is decoded, in batches; images are not), and the transport delay (log time minus
header stamp). Measured on header stamps where the message has a header, on log times otherwise; intervals run
between the messages a conversion keeps (`TopicStats`), so the inspector's and the converter's gap counts agree.
The spec check names each problem with the topic and time, the way the converter will meet it: errors for what
it refuses, warnings for what it repairs (drops, splits), saying what it will do under `ConversionPolicies`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tp_policy_node.data.bag_reader import BagSource, header_stamp_s
from tp_policy_node.data.joint_state_batch import JointStateBatchDecoder
from tp_wam_bridge.cell_spec import CellSpec, stream_read
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.typestore import jazzy_typestore

MAX_LISTED = 10  # gaps / stamp problems listed per topic (all are counted)

JOINT_STATE = "sensor_msgs/msg/JointState"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
HAND_COMMAND = "tp_msgs/msg/HandCommand"


@dataclass
class NonFiniteRuns:
    """Where one value column (a joint's position, velocity or effort; a hand command velocity) was NaN or Inf."""

    count: int = 0  # messages
    first_s: float | None = None
    last_s: float | None = None
    runs: list = field(default_factory=list)  # [[start_s, end_s, messages]], the first MAX_LISTED
    run_count: int = 0
    _open: bool = False  # the last message seen was bad: a bad first message of the next batch continues the run

    def add(self, bad: np.ndarray, stamps: np.ndarray) -> None:
        idx = np.flatnonzero(bad)
        if not len(idx):
            self._open = False
            return
        self.count += len(idx)
        self.first_s = float(stamps[idx[0]]) if self.first_s is None else self.first_s
        self.last_s = float(stamps[idx[-1]])
        for k, run in enumerate(np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)):
            if k == 0 and run[0] == 0 and self._open:
                if len(self.runs) == self.run_count:  # the open run is listed: extend it
                    self.runs[-1][1] = float(stamps[run[-1]])
                    self.runs[-1][2] += len(run)
                continue
            self.run_count += 1
            if len(self.runs) < MAX_LISTED:
                self.runs.append([float(stamps[run[0]]), float(stamps[run[-1]]), len(run)])
        self._open = bool(bad[-1])

    def to_dict(self) -> dict:
        return {"messages": self.count, "first_s": self.first_s, "last_s": self.last_s, "runs": self.run_count,
                "listed_runs": [{"start_s": a, "end_s": b, "messages": n} for a, b, n in self.runs]}

    def describe(self) -> str:
        """'50 message(s) at t=1700000001.200..1700000001.298 s (0.098 s)' (+ how many separate runs)."""
        span = self.last_s - self.first_s
        more = f" in {self.run_count} runs" if self.run_count > 1 else ""
        return f"{self.count} message(s){more} at t={self.first_s:.3f}..{self.last_s:.3f} s ({span:.3f} s)"


@dataclass
class TopicStats:
    """Streaming measurements of one topic (feed stamps in log order with `add`).

    Intervals and gaps are measured between the messages a conversion keeps: a stamp at or before the newest
    kept one (duplicated, backwards) is counted as such and skipped, so one backwards stamp adds no phantom gap;
    messages marked invalid (NaN / Inf in values the conversion reads) are skipped too, so the hole they leave
    counts as the gap it will be.
    """

    topic: str
    msgtype: str
    gap_tolerance_s: float | None = None
    count: int = 0
    first_s: float | None = None
    last_s: float | None = None
    max_interval_s: float = 0.0
    max_interval_at_s: float | None = None
    gaps: int = 0
    gap_list: list = field(default_factory=list)  # [(t_s, interval_s)], first MAX_LISTED
    duplicates: int = 0
    backwards: int = 0
    stamp_problems: list = field(default_factory=list)  # [(t_s, kind)], first MAX_LISTED
    delay_sum_s: float = 0.0
    delay_max_s: float = 0.0
    stamped: bool = True  # header stamps (False: log times)
    invalid: int = 0  # messages skipped for NaN / Inf values
    non_finite: dict[str, NonFiniteRuns] = field(default_factory=dict)  # column name -> where it was NaN / Inf
    _newest_kept_s: float | None = None

    def add(self, stamps_s: np.ndarray, log_s: np.ndarray, valid: np.ndarray | None = None) -> None:
        stamps = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        if not stamps.size:
            return
        delays = np.asarray(log_s, dtype=np.float64).reshape(-1) - stamps
        self.delay_sum_s += float(delays.sum())
        self.delay_max_s = max(self.delay_max_s, float(delays.max()))
        newest = self._newest_kept_s
        ordered = (newest is None or stamps[0] > newest) and bool(np.all(np.diff(stamps) > 0))
        if ordered and (valid is None or bool(np.all(valid))):
            kept = stamps
        else:  # the rare case, message by message as the resampler meets it (order first, then values)
            keep = np.zeros(len(stamps), dtype=bool)
            for i, t in enumerate(stamps.tolist()):
                if newest is not None and t <= newest:
                    kind = "duplicate" if t == newest else "backwards"
                    if kind == "duplicate":
                        self.duplicates += 1
                    else:
                        self.backwards += 1
                    if len(self.stamp_problems) < MAX_LISTED:
                        self.stamp_problems.append((t, kind))
                elif valid is not None and not valid[i]:
                    self.invalid += 1
                else:
                    keep[i] = True
                    newest = t
            kept = stamps[keep]
        if len(kept):
            prev = np.concatenate([[self._newest_kept_s], kept]) if self._newest_kept_s is not None else kept
            d = np.diff(prev)
            base = kept[len(kept) - len(d):]
            if len(d):
                i = int(np.argmax(d))
                if d[i] > self.max_interval_s:
                    self.max_interval_s, self.max_interval_at_s = float(d[i]), float(base[i] - d[i])
                if self.gap_tolerance_s is not None:
                    over = d > self.gap_tolerance_s
                    self.gaps += int(over.sum())
                    for t, g in zip(base[over][: MAX_LISTED - len(self.gap_list)], d[over]):
                        self.gap_list.append((float(t - g), float(g)))
            self._newest_kept_s = float(kept[-1])
        self.count += len(stamps)
        self.first_s = float(stamps[0]) if self.first_s is None else self.first_s
        self.last_s = float(max(stamps.max(), self.last_s if self.last_s is not None else -np.inf))

    def add_values(self, stamps_s: np.ndarray, columns: dict[str, np.ndarray]) -> None:
        """Track NaN / Inf per value column (name -> (n,) values of the messages stamped `stamps_s`)."""
        stamps = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        for name, values in columns.items():
            bad = ~np.isfinite(values)
            if bad.any() or name in self.non_finite:
                self.non_finite.setdefault(name, NonFiniteRuns()).add(bad, stamps)

    @property
    def duration_s(self) -> float:
        return 0.0 if self.first_s is None else self.last_s - self.first_s

    @property
    def rate_hz(self) -> float | None:
        return (self.count - 1) / self.duration_s if self.count > 1 and self.duration_s > 0 else None

    def to_dict(self) -> dict:
        return {
            "type": self.msgtype,
            "count": self.count,
            "rate_hz": None if self.rate_hz is None else round(self.rate_hz, 3),
            "first_s": self.first_s,
            "last_s": self.last_s,
            "duration_s": round(self.duration_s, 6),
            "max_interval_s": round(self.max_interval_s, 6),
            "max_interval_at_s": self.max_interval_at_s,
            "gap_tolerance_s": self.gap_tolerance_s,
            "gaps": self.gaps,
            "gap_list": [{"t_s": t, "interval_s": round(g, 6)} for t, g in self.gap_list],
            "duplicates": self.duplicates,
            "backwards": self.backwards,
            "stamp_problems": [{"t_s": t, "kind": k} for t, k in self.stamp_problems],
            "non_finite_messages": self.invalid,
            "non_finite": {k: v.to_dict() for k, v in self.non_finite.items() if v.count},
            "mean_delay_s": round(self.delay_sum_s / self.count, 6) if self.count else None,
            "max_delay_s": round(self.delay_max_s, 6),
            "stamps": "header" if self.stamped else "log time",
        }


@dataclass(frozen=True)
class ExpectedTopic:
    """A topic the cell spec names: its type(s), rate, gap tolerance and whether conversion needs it."""

    topic: str
    types: tuple[str, ...]
    rate_hz: float | None
    gap_tolerance_s: float | None
    required: bool
    role: str  # 'follower', 'camera front', ...
    joints: tuple[str, ...] = ()


def expected_topics(spec: CellSpec, hand_command_from: str = "applied") -> dict[str, ExpectedTopic]:
    """Every topic of the spec; `required` where the state, low-dim conditioning or policy cameras read it.

    hand_command_from='hand_joint_states': the applied hand command is derived from the hand's joint states
    (ConverterConfig.hand_command_from), so the applied topic is not required and the hand's is.
    """
    sources = {stream_read(f)[0] for f in tuple(spec.state) + tuple(spec.conditioning.low_dim)}
    derive = hand_command_from == "hand_joint_states" and "hand_command_applied" in sources
    r = spec.resample
    out: dict[str, ExpectedTopic] = {}
    for role in ("follower", "leader"):
        g = getattr(spec, role)
        out[g.topic] = ExpectedTopic(g.topic, (JOINT_STATE,), g.rate_hz, r.max_joint_gap_s, role in sources, role,
                                     g.joints)
    h = spec.hand
    out[h.state.topic] = ExpectedTopic(h.state.topic, (JOINT_STATE,), h.state.rate_hz, r.max_hand_staleness_s,
                                       "hand" in sources or derive, "hand", h.state.joints)
    out[h.applied_topic] = ExpectedTopic(h.applied_topic, (HAND_COMMAND,), h.applied_rate_hz,
                                         r.max_hand_staleness_s, "hand_command_applied" in sources and not derive,
                                         "hand_command_applied")
    out[h.command_topic] = ExpectedTopic(h.command_topic, (HAND_COMMAND,), None, None, False, "hand_command")
    if spec.scene is not None:  # the simulator's privileged true scene state (simulated bags only)
        s = spec.scene
        out[s.topic] = ExpectedTopic(s.topic, (JOINT_STATE,), s.rate_hz, r.max_hand_staleness_s, "scene" in sources,
                                     "scene", s.joints)
    used = set(spec.conditioning.cameras)
    for cam in spec.cameras:
        kind = COMPRESSED if cam.transport == "compressed" else IMAGE
        out[cam.topic] = ExpectedTopic(cam.topic, (kind,), cam.fps, cam.max_staleness_s, cam.name in used,
                                       f"camera {cam.name}")
    out[spec.topics.arbitration] = ExpectedTopic(spec.topics.arbitration, ("tp_msgs/msg/ArbitrationState",), 10.0,
                                                 None, False, "arbitration")
    return out


def read_fields(spec: CellSpec, source: str) -> tuple[str, ...]:
    """The JointState fields ('position', 'velocity', 'effort') the spec's state and conditioning read of a source;
    a message with NaN / Inf in one of them is dropped by the conversion."""
    reads = [stream_read(f) for f in tuple(spec.state) + tuple(spec.conditioning.low_dim)]
    fields = {fld for src, fld in reads if src == source}
    return tuple(x for x in ("position", "velocity", "effort") if x in fields)


def missing_topic_hint(spec: CellSpec, topic: str, present) -> str:
    """What to change when a topic the spec needs is absent, where the bag shows it ('' if nothing to suggest)."""
    present = set(present)
    for cam in spec.cameras:
        if cam.topic != topic:
            continue
        if cam.transport == "raw" and f"{topic}/compressed" in present:
            return (f"; the bag has {topic}/compressed: set `transport: compressed` and `topic: {topic}/compressed` "
                    f"for camera {cam.name!r} in the cell spec")
        if cam.transport == "compressed" and topic.removesuffix("/compressed") in present:
            return (f"; the bag has {topic.removesuffix('/compressed')}: set `transport: raw` and `topic: "
                    f"{topic.removesuffix('/compressed')}` for camera {cam.name!r} in the cell spec")
    if spec.scene is not None and topic == spec.scene.topic:
        return ("; the scene state is the simulator's privileged ground truth: only bags written by the simulated "
                "cell (tools/sim_demos.py) have it; a real recording converts with a spec without it (cell_real)")
    if topic == spec.hand.applied_topic and spec.hand.state.topic in present:
        return ("; to derive the applied hand command from the hand's joint states instead, convert with "
                "--hand-command-from hand_joint_states (ConverterConfig.hand_command_from)")
    return ""


def recording_topics(spec: CellSpec) -> list[str]:
    """Exactly the topics a demo recording of this cell needs (tools/record_demo.sh records these)."""
    topics = list(expected_topics(spec))
    if spec.topics.action_chunk not in topics:
        topics.append(spec.topics.action_chunk)  # policy rollouts are recorded with the same command
    return topics


@dataclass
class Inspection:
    bag: str
    storage: str
    salvaged: str | None
    size_bytes: int
    topics: dict[str, TopicStats]
    errors: list[str]  # the converter would refuse the bag (or lose data) for these
    warnings: list[str]  # what the converter will repair (drop, split) and what merely differs from the spec

    @property
    def ok(self) -> bool:
        return not self.errors

    def to_dict(self) -> dict:
        return {
            "bag": self.bag,
            "storage": self.storage,
            "salvaged": self.salvaged,
            "size_bytes": self.size_bytes,
            "satisfies_spec": self.ok,
            "errors": self.errors,
            "warnings": self.warnings,
            "topics": {t: s.to_dict() for t, s in self.topics.items()},
        }


@dataclass(frozen=True)
class ConversionPolicies:
    """The converter's choices the inspector grades a bag by (the same names as ConverterConfig's keys)."""

    on_gap: str = "split"  # episodes.on_gap
    backward_stamps: str = "drop"
    duplicate_stamps: str = "drop"
    non_finite_joints: str = "drop"
    hand_command_from: str = "applied"


class _ValueTracker:
    """Decodes one topic's JointStates (batch decoder) or HandCommands and tracks NaN / Inf per column."""

    def __init__(self, st: TopicStats, store, joints: tuple[str, ...] | None, read: tuple[str, ...]):
        self.st, self.store = st, store
        self.joints = joints  # None: the names of the topic's first message
        self.read = read  # fields whose NaN makes the conversion drop the message
        self.decoder: JointStateBatchDecoder | None = None
        self.error: str | None = None

    def feed(self, datas: list, logs: np.ndarray) -> None:
        if self.error is not None:
            self.st.add(self._stamps(datas, logs), logs)
            return
        if self.st.msgtype == HAND_COMMAND:
            stamps, cols = [], []
            for d in datas:
                msg = self.store.deserialize_cdr(bytes(d), HAND_COMMAND)
                stamps.append(cv.stamp_to_s(msg.header.stamp))
                cols.append((float(msg.spread_velocity_rad_s), float(msg.grasp_velocity_rad_s)))
            stamps, vals = np.array(stamps), np.array(cols).reshape(-1, 2)
            self.st.add_values(stamps, {"spread_velocity": vals[:, 0], "grasp_velocity": vals[:, 1]})
            valid = np.all(np.isfinite(vals), axis=1) if self.read else None
            self.st.add(stamps, logs, valid)
            return
        if self.decoder is None:
            names = self.joints
            if names is None:
                try:
                    names = tuple(self.store.deserialize_cdr(bytes(datas[0]), JOINT_STATE).name)
                except Exception as exc:
                    self.error = f"cannot be deserialized: {type(exc).__name__}: {exc}"
                    self.st.add(self._stamps(datas, logs), logs)
                    return
            self.decoder = JointStateBatchDecoder(names, self.store)
        try:
            batch = self.decoder.decode(datas, allow_nan=True)
        except cv.MessageError as exc:
            stamp = header_stamp_s(datas[getattr(exc, "index", 0)])
            self.error = f"{exc} (at t={stamp:.6f} s; values are not checked from there on)" if stamp else str(exc)
            self.st.add(self._stamps(datas, logs), logs)
            return
        cols, valid = {}, np.ones(len(batch.stamps_s), dtype=bool)
        for name, arr in (("position", batch.position), ("velocity", batch.velocity), ("effort", batch.effort)):
            if arr is None:
                continue
            for j, joint in enumerate(self.decoder.wanted):
                cols[joint if name == "position" else f"{joint}.{name}"] = arr[:, j]
            if name in self.read:
                valid &= np.all(np.isfinite(arr), axis=1)
        self.st.add_values(batch.stamps_s, cols)
        self.st.add(batch.stamps_s, logs, valid if self.read else None)

    @staticmethod
    def _stamps(datas, logs) -> np.ndarray:
        return np.array([s if (s := header_stamp_s(d)) is not None else lg for d, lg in zip(datas, logs)])


def inspect_bag(path, spec: CellSpec | None = None, salvage: bool = True,
                policies: ConversionPolicies | None = None) -> Inspection:
    """Measure every topic of a bag and check it against `spec` (no check without a spec).

    Joint states (and hand commands) are decoded, every message, to find NaN / Inf values per joint; images are
    not decoded (only each expected camera's first frame, to check its encoding and size).
    """
    pol = policies or ConversionPolicies()
    expected = expected_topics(spec, pol.hand_command_from) if spec is not None else {}
    store = jazzy_typestore()
    errors: list[str] = []
    warnings: list[str] = []
    with BagSource(path, salvage=salvage) as bag:
        stats = {
            t: TopicStats(t, info.msgtype, expected[t].gap_tolerance_s if t in expected else None)
            for t, info in bag.topics.items()
        }
        trackers: dict[str, _ValueTracker] = {}
        for t, st in stats.items():
            exp = expected.get(t)
            if st.msgtype == JOINT_STATE:
                role = exp.role if exp is not None else None
                read = read_fields(spec, role) if exp is not None and exp.required and spec is not None else ()
                ok_type = exp is None or JOINT_STATE in exp.types
                trackers[t] = _ValueTracker(st, store, exp.joints if exp is not None and ok_type else None, read)
            elif st.msgtype == HAND_COMMAND:
                trackers[t] = _ValueTracker(st, store, None, ("velocity",) if exp is not None and exp.required else ())
        first_msgs: dict[str, bytes] = {}
        pending: dict[str, tuple[list, list]] = {t: ([], []) for t in stats}

        def flush(topic):
            s, lg = pending[topic]
            if not s:
                return
            if topic in trackers:
                trackers[topic].feed(s, np.array(lg))
            else:
                stats[topic].add(np.array(s), np.array(lg))
            s.clear()
            lg.clear()

        for m in bag.messages():
            st = stats[m.topic]
            log_s = m.log_time_ns * 1e-9
            if m.topic in expected and m.topic not in first_msgs:
                first_msgs[m.topic] = bytes(m.data)
            s, lg = pending[m.topic]
            if m.topic in trackers:
                s.append(bytes(m.data))  # a copy: a view would keep the whole decompressed chunk (images) alive
            else:
                stamp = header_stamp_s(m.data)
                if stamp is None or not _has_header(m.msgtype):
                    st.stamped = False
                    stamp = log_s
                s.append(stamp)
            lg.append(log_s)
            if len(s) >= 4096:
                flush(m.topic)
        for t in pending:
            flush(t)
        name = str(bag.path)
        if bag.salvaged:
            warnings.append(f"{name}: only the readable part is used: {bag.salvaged}")
        if not any(st.count for st in stats.values()):
            errors.append(f"{name}: the bag holds no messages")
        for topic, exp in expected.items():
            st = stats.get(topic)
            where = f"{name}: {exp.role} ({topic})"
            if st is None and exp.role == "scene" and not exp.required:
                continue  # the simulator's privileged scene state: only simulated bags have it, and none need it
            if st is None or st.count == 0:
                (errors if exp.required else warnings).append(
                    f"{where}: {'missing' if st is None else 'no messages'}"
                    + (" (required by the cell spec's state / conditioning)" if exp.required else "")
                    + (missing_topic_hint(spec, topic, bag.topics) if st is None else "")
                )
                continue
            if st.msgtype not in exp.types:
                errors.append(f"{where}: type {st.msgtype}, the cell spec expects {' or '.join(exp.types)}")
                continue
            _check_stream(where, st, exp, pol, errors, warnings)
            tracker = trackers.get(topic)
            if tracker is not None and tracker.error:
                errors.append(f"{where}: {tracker.error}")
            _check_values(where, st, exp, tracker.read if tracker is not None else (), pol, errors, warnings)
            if topic in first_msgs:
                _check_content(where, first_msgs[topic], st, exp, spec, store, errors, warnings)
        for topic, st in stats.items():
            if topic not in expected and st.non_finite:
                for col, nf in st.non_finite.items():
                    warnings.append(f"{name}: {topic}: NaN/Inf in {col}: {nf.describe()} (the cell spec does not "
                                    "read this topic)")
        if spec is not None:
            _check_overlap(name, stats, expected, errors)
        return Inspection(name, bag.storage, bag.salvaged, bag.size_bytes, stats, errors, warnings)


def _has_header(msgtype: str) -> bool:
    return msgtype in (JOINT_STATE, IMAGE, COMPRESSED, HAND_COMMAND, "tp_msgs/msg/ArbitrationState",
                       "tp_msgs/msg/ActionChunk")


def _split_or_drop(pol: ConversionPolicies) -> str:
    if pol.on_gap == "drop":
        return "conversion drops the demo that holds it (episodes.on_gap: drop)"
    return "conversion splits the demo there (episodes.on_gap: split; a part shorter than episodes.min_demo_s is " \
           "dropped)"


def _check_stream(where, st: TopicStats, exp: ExpectedTopic, pol: ConversionPolicies, errors, warnings) -> None:
    if exp.rate_hz and st.rate_hz is not None and abs(st.rate_hz - exp.rate_hz) > 0.2 * exp.rate_hz:
        warnings.append(f"{where}: measured {st.rate_hz:.1f} Hz, the cell spec says {exp.rate_hz:.1f} Hz")
    for kind, count, key in (("backwards", st.backwards, "backward_stamps"),
                             ("duplicate", st.duplicates, "duplicate_stamps")):
        if not count:
            continue
        t, _ = next((p for p in st.stamp_problems if p[1] == kind), (st.first_s, ""))
        what = f"{count} stamp(s) go backwards" if kind == "backwards" else f"{count} duplicated stamp(s)"
        what += f" (first at t={t:.6f} s)"
        policy = getattr(pol, key)
        if not exp.required:
            warnings.append(f"{where}: {what}")
        elif policy == "fail":
            flag = " or --backward-stamps drop" if kind == "backwards" else ""
            errors.append(f"{where}: {what}; conversion fails the bag ({key}: fail; set {key}: drop{flag} to drop "
                          "these messages)")
        else:
            warnings.append(f"{where}: {what}; conversion drops these messages ({key}: drop)")
    if st.gaps:
        t, g = st.gap_list[0]
        text = (f"{where}: {st.gaps} gap(s) longer than {exp.gap_tolerance_s:.3f} s (first at t={t:.3f} s, "
                f"{g:.3f} s)")
        warnings.append(text + (f"; {_split_or_drop(pol)}" if exp.required else ""))


def _check_values(where, st: TopicStats, exp: ExpectedTopic, read: tuple[str, ...], pol: ConversionPolicies, errors,
                  warnings) -> None:
    for col, nf in st.non_finite.items():
        if not nf.count:
            continue
        text = f"{where}: NaN/Inf in {col}: {nf.describe()}"
        field_ = col.rsplit(".", 1)[1] if "." in col else ("velocity" if st.msgtype == HAND_COMMAND else "position")
        if not exp.required:
            warnings.append(text + " (the cell spec does not read this topic)")
        elif field_ not in read:
            warnings.append(text + f" (the cell spec does not read the {field_}: conversion keeps these messages)")
        elif pol.non_finite_joints == "fail":
            errors.append(text + "; conversion fails the bag (non_finite_joints: fail; set non_finite_joints: drop "
                                 "to drop these messages)")
        else:
            gap = (f"; the hole is a gap: {_split_or_drop(pol)}" if st.gaps and exp.gap_tolerance_s is not None
                   and any(t <= nf.last_s and nf.first_s <= t + g for t, g in st.gap_list) else "")
            warnings.append(text + "; conversion drops these messages (non_finite_joints: drop)" + gap)


def _check_content(where, data, st, exp, spec, store, errors, warnings) -> None:
    if st.msgtype in (JOINT_STATE, HAND_COMMAND):
        return  # every message was decoded above
    try:
        msg = store.deserialize_cdr(data, st.msgtype)
    except Exception as exc:
        errors.append(f"{where}: first message cannot be deserialized: {exc}")
        return
    t = cv.stamp_to_s(msg.header.stamp)
    try:
        if st.msgtype == IMAGE:
            rgb = cv.image_to_rgb(msg)
            cam = spec.camera(exp.role.split(" ", 1)[1])
            if (rgb.shape[1], rgb.shape[0]) != (cam.width, cam.height):
                warnings.append(
                    f"{where}: frames are {rgb.shape[1]}x{rgb.shape[0]}, the cell spec says {cam.width}x{cam.height} "
                    f"(they are resized to {cam.policy_width}x{cam.policy_height})"
                )
        elif st.msgtype == COMPRESSED:
            cv.compressed_to_rgb(msg)
    except cv.MessageError as exc:
        errors.append(f"{where} at t={t:.6f} s: {exc}")


def _check_overlap(name, stats, expected, errors) -> None:
    spans = {t: (s.first_s, s.last_s) for t, s in stats.items() if t in expected and expected[t].required and s.count}
    if len(spans) < 2:
        return
    start = max(a for a, _ in spans.values())
    end = min(b for _, b in spans.values())
    if start >= end:
        listed = ", ".join(f"{t} {a:.3f}..{b:.3f} s" for t, (a, b) in spans.items())
        errors.append(f"{name}: the required topics never all have data at the same time (different clocks?): "
                      f"{listed}")


TOPIC_COLUMN = 40  # wide enough for /cameras/wrist/image_raw/compressed; longer names push the row right


def format_inspection(ins: Inspection) -> str:
    """A human-readable report: one line per topic, then the spec check."""
    lines = [f"bag {ins.bag} ({ins.storage}, {ins.size_bytes / 1e6:.1f} MB)"]
    if ins.salvaged:
        lines.append(f"  salvaged: {ins.salvaged}")
    w = max([TOPIC_COLUMN] + [len(t) for t in ins.topics])
    header = f"  {'topic':{w}} {'type':32} {'count':>7} {'rate Hz':>8} {'span s':>8} {'max gap s':>9} {'gaps':>5} " \
             f"{'dup':>4} {'back':>4} {'NaN':>5} {'delay ms':>8}"
    lines.append(header)
    for t in sorted(ins.topics):
        s = ins.topics[t]
        rate = f"{s.rate_hz:8.2f}" if s.rate_hz is not None else f"{'-':>8}"
        delay = f"{1e3 * s.delay_sum_s / s.count:8.2f}" if s.count and s.stamped else f"{'-':>8}"
        nan = max((nf.count for nf in s.non_finite.values()), default=0)
        lines.append(f"  {t:{w}} {s.msgtype:32} {s.count:7d} {rate} {s.duration_s:8.2f} {s.max_interval_s:9.4f} "
                     f"{s.gaps:5d} {s.duplicates:4d} {s.backwards:4d} {nan:5d} {delay}")
    for e in ins.errors:
        lines.append(f"  ERROR: {e}")
    for w_ in ins.warnings:
        lines.append(f"  warning: {w_}")
    if not ins.ok:
        verdict = "no"
    elif ins.warnings:
        verdict = f"yes, with {len(ins.warnings)} warning(s) (what conversion will do is said above)"
    else:
        verdict = "yes"
    lines.append(f"  satisfies the cell spec: {verdict}")
    return "\n".join(lines)
