"""What a recorded bag holds, measured, and whether it satisfies a cell spec (tools/inspect_bag.py, the converter).

Per topic: message type, count, measured rate, stamp span, the longest interval and the intervals longer than
the spec's tolerance for that stream, duplicated and backwards stamps, and the transport delay (log time minus
header stamp). Measured on header stamps where the message has a header, on log times otherwise.
The spec check names each problem with the topic and time, the way the converter will meet it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tp_policy_node.data.bag_reader import BagSource, header_stamp_s
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.typestore import jazzy_typestore

MAX_LISTED = 10  # gaps / stamp problems listed per topic (all are counted)

JOINT_STATE = "sensor_msgs/msg/JointState"
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
HAND_COMMAND = "tp_msgs/msg/HandCommand"


@dataclass
class TopicStats:
    """Streaming measurements of one topic (feed stamps in log order with `add`)."""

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

    def add(self, stamps_s: np.ndarray, log_s: np.ndarray) -> None:
        stamps = np.asarray(stamps_s, dtype=np.float64).reshape(-1)
        if not stamps.size:
            return
        delays = np.asarray(log_s, dtype=np.float64).reshape(-1) - stamps
        self.delay_sum_s += float(delays.sum())
        self.delay_max_s = max(self.delay_max_s, float(delays.max()))
        prev = np.concatenate([[self.last_s], stamps]) if self.last_s is not None else stamps
        d = np.diff(prev)
        base = stamps[-len(d):] if len(d) else stamps[:0]
        if len(d):
            dup, back = d == 0, d < 0
            self.duplicates += int(dup.sum())
            self.backwards += int(back.sum())
            listed = [(float(t), "duplicate") for t in base[dup]] + [(float(t), "backwards") for t in base[back]]
            for t, kind in sorted(listed):
                if len(self.stamp_problems) < MAX_LISTED:
                    self.stamp_problems.append((t, kind))
            i = int(np.argmax(d))
            if d[i] > self.max_interval_s:
                self.max_interval_s, self.max_interval_at_s = float(d[i]), float(base[i] - d[i])
            if self.gap_tolerance_s is not None:
                over = d > self.gap_tolerance_s
                self.gaps += int(over.sum())
                for t, g in zip(base[over][: MAX_LISTED - len(self.gap_list)], d[over]):
                    self.gap_list.append((float(t - g), float(g)))
        self.count += len(stamps)
        self.first_s = float(stamps[0]) if self.first_s is None else self.first_s
        # The newest stamp, not the last one, so one backwards stamp is not counted twice.
        self.last_s = float(max(stamps.max(), self.last_s if self.last_s is not None else -np.inf))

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


def expected_topics(spec: CellSpec) -> dict[str, ExpectedTopic]:
    """Every topic of the spec; `required` where the state, low-dim conditioning or policy cameras read it."""
    sources = {f.source for f in tuple(spec.state) + tuple(spec.conditioning.low_dim)}
    r = spec.resample
    out: dict[str, ExpectedTopic] = {}
    for role in ("follower", "leader"):
        g = getattr(spec, role)
        out[g.topic] = ExpectedTopic(g.topic, (JOINT_STATE,), g.rate_hz, r.max_joint_gap_s, role in sources, role,
                                     g.joints)
    h = spec.hand
    out[h.state.topic] = ExpectedTopic(h.state.topic, (JOINT_STATE,), h.state.rate_hz, r.max_hand_staleness_s,
                                       "hand" in sources, "hand", h.state.joints)
    out[h.applied_topic] = ExpectedTopic(h.applied_topic, (HAND_COMMAND,), h.applied_rate_hz,
                                         r.max_hand_staleness_s, "hand_command_applied" in sources,
                                         "hand_command_applied")
    out[h.command_topic] = ExpectedTopic(h.command_topic, (HAND_COMMAND,), None, None, False, "hand_command")
    used = set(spec.conditioning.cameras)
    for cam in spec.cameras:
        kind = COMPRESSED if cam.transport == "compressed" else IMAGE
        out[cam.topic] = ExpectedTopic(cam.topic, (kind,), cam.fps, cam.max_staleness_s, cam.name in used,
                                       f"camera {cam.name}")
    out[spec.topics.arbitration] = ExpectedTopic(spec.topics.arbitration, ("tp_msgs/msg/ArbitrationState",), 10.0,
                                                 None, False, "arbitration")
    return out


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
    warnings: list[str]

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


def inspect_bag(path, spec: CellSpec | None = None, salvage: bool = True) -> Inspection:
    """Measure every topic of a bag and check it against `spec` (no check without a spec)."""
    expected = expected_topics(spec) if spec is not None else {}
    store = jazzy_typestore()
    errors: list[str] = []
    warnings: list[str] = []
    with BagSource(path, salvage=salvage) as bag:
        stats = {
            t: TopicStats(t, info.msgtype, expected[t].gap_tolerance_s if t in expected else None)
            for t, info in bag.topics.items()
        }
        first_msgs: dict[str, bytes] = {}
        pending: dict[str, tuple[list, list]] = {t: ([], []) for t in stats}
        for m in bag.messages():
            stamp = header_stamp_s(m.data)
            st = stats[m.topic]
            if stamp is None or not _has_header(m.msgtype):
                st.stamped = False
                stamp = m.log_time_ns * 1e-9
            if m.topic in expected and m.topic not in first_msgs:
                first_msgs[m.topic] = bytes(m.data)
            s, lg = pending[m.topic]
            s.append(stamp)
            lg.append(m.log_time_ns * 1e-9)
            if len(s) >= 4096:
                st.add(np.array(s), np.array(lg))
                s.clear()
                lg.clear()
        for t, (s, lg) in pending.items():
            stats[t].add(np.array(s), np.array(lg))
        name = str(bag.path)
        if bag.salvaged:
            warnings.append(f"{name}: only the readable part is used: {bag.salvaged}")
        if not any(st.count for st in stats.values()):
            errors.append(f"{name}: the bag holds no messages")
        for topic, exp in expected.items():
            st = stats.get(topic)
            where = f"{name}: {exp.role} ({topic})"
            if st is None or st.count == 0:
                (errors if exp.required else warnings).append(
                    f"{where}: {'missing' if st is None else 'no messages'}"
                    + (" (required by the cell spec's state / conditioning)" if exp.required else "")
                )
                continue
            if st.msgtype not in exp.types:
                errors.append(f"{where}: type {st.msgtype}, the cell spec expects {' or '.join(exp.types)}")
                continue
            _check_stream(where, st, exp, errors if exp.required else warnings, warnings)
            if topic in first_msgs:
                _check_content(where, first_msgs[topic], st, exp, spec, store, errors, warnings)
        if spec is not None:
            _check_overlap(name, stats, expected, errors)
        return Inspection(name, bag.storage, bag.salvaged, bag.size_bytes, stats, errors, warnings)


def _has_header(msgtype: str) -> bool:
    return msgtype in (JOINT_STATE, IMAGE, COMPRESSED, HAND_COMMAND, "tp_msgs/msg/ArbitrationState",
                       "tp_msgs/msg/ActionChunk")


def _check_stream(where, st: TopicStats, exp: ExpectedTopic, errors, warnings) -> None:
    if exp.rate_hz and st.rate_hz is not None and abs(st.rate_hz - exp.rate_hz) > 0.2 * exp.rate_hz:
        warnings.append(f"{where}: measured {st.rate_hz:.1f} Hz, the cell spec says {exp.rate_hz:.1f} Hz")
    if st.backwards:
        t, _ = next((p for p in st.stamp_problems if p[1] == "backwards"), (st.first_s, ""))
        errors.append(f"{where}: {st.backwards} stamp(s) go backwards (first at t={t:.6f} s)")
    if st.duplicates:
        t, _ = next((p for p in st.stamp_problems if p[1] == "duplicate"), (st.first_s, ""))
        warnings.append(f"{where}: {st.duplicates} duplicated stamp(s) (first at t={t:.6f} s); they are dropped")
    if st.gaps:
        t, g = st.gap_list[0]
        errors.append(
            f"{where}: {st.gaps} gap(s) longer than {exp.gap_tolerance_s:.3f} s (first at t={t:.3f} s, {g:.3f} s); "
            "the demo is split or dropped there"
        )


def _check_content(where, data, st, exp, spec, store, errors, warnings) -> None:
    try:
        msg = store.deserialize_cdr(data, st.msgtype)
    except Exception as exc:
        errors.append(f"{where}: first message cannot be deserialized: {exc}")
        return
    t = cv.stamp_to_s(msg.header.stamp)
    try:
        if st.msgtype == JOINT_STATE:
            cv.joint_state_to_arrays(msg, exp.joints, allow_nan=True)
        elif st.msgtype == IMAGE:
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


def format_inspection(ins: Inspection) -> str:
    """A human-readable report: one line per topic, then the spec check."""
    lines = [f"bag {ins.bag} ({ins.storage}, {ins.size_bytes / 1e6:.1f} MB)"]
    if ins.salvaged:
        lines.append(f"  salvaged: {ins.salvaged}")
    header = f"  {'topic':34} {'type':32} {'count':>7} {'rate Hz':>8} {'span s':>8} {'max gap s':>9} {'gaps':>5} " \
             f"{'dup':>4} {'back':>4} {'delay ms':>8}"
    lines.append(header)
    for t in sorted(ins.topics):
        s = ins.topics[t]
        rate = f"{s.rate_hz:8.2f}" if s.rate_hz is not None else f"{'-':>8}"
        delay = f"{1e3 * s.delay_sum_s / s.count:8.2f}" if s.count and s.stamped else f"{'-':>8}"
        lines.append(f"  {t:34} {s.msgtype:32} {s.count:7d} {rate} {s.duration_s:8.2f} {s.max_interval_s:9.4f} "
                     f"{s.gaps:5d} {s.duplicates:4d} {s.backwards:4d} {delay}")
    for e in ins.errors:
        lines.append(f"  ERROR: {e}")
    for w in ins.warnings:
        lines.append(f"  warning: {w}")
    lines.append(f"  satisfies the cell spec: {'yes' if ins.ok else 'no'}")
    return "\n".join(lines)
