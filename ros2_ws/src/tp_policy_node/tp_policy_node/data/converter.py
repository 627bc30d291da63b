"""Recorded bags -> a training dataset (tools/convert_bags.py), streaming, one bag per worker.

Each bag is read in log order (BagSource), its messages decoded (JointStates in batches, images lazily: only
the frames a tick uses are deserialized, decoded and resized), pushed into the shared `Resampler` exactly as
the policy node pushes live messages, and the grid rows it releases are cut into demos (`EpisodeAssembler`)
and streamed into a per-bag part file. A bag that fails leaves nothing behind: its part file is deleted, and
the output is assembled from the part files of the bags that succeeded (compressed chunks copied, not
re-encoded), written to a temporary file and moved into place at the end. Memory stays bounded whatever the
length of a bag (nothing holds more than a few seconds of messages or one block of rows).

Bad input is reported with the bag, topic and time: missing required topics, wrong message types, joint
names that do not match the spec, non-monotonic or duplicated stamps, NaN joint values, gaps longer than the
tolerance (split or drop), truncated MCAP files (readable part salvaged), unknown image encodings, empty bags.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
import traceback
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import h5py
import numpy as np

from tp_policy_node.data.bag_inspect import (
    COMPRESSED,
    HAND_COMMAND,
    IMAGE,
    JOINT_STATE,
    TOPIC_COLUMN,
    TopicStats,
    expected_topics,
    missing_topic_hint,
    read_fields,
)
from tp_policy_node.data.bag_reader import BagError, BagSource, header_stamp_s
from tp_policy_node.data.dataset_file import DatasetWriter
from tp_policy_node.data.episodes import EpisodeAssembler, EpisodeRule
from tp_policy_node.data.joint_state_batch import JointStateBatchDecoder
from tp_policy_node.data.resampler import JOINT_SOURCES, NotReady, Rejected, Resampler
from tp_policy_node.data.task import bag_task, common_task
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import atomic_write_text, to_dict
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.typestore import jazzy_typestore

Policy = Literal["drop", "fail"]
CONVERTER_VERSION = 1
# The converter config key that decides each kind of rejected message (named in errors and summaries).
POLICY_KEYS = {"duplicate": "duplicate_stamps", "backwards": "backward_stamps", "not_finite": "non_finite_joints"}


@dataclass(frozen=True)
class ConverterConfig:
    """How bags become demos (YAML-loadable with config_io; saved into the dataset's attributes)."""

    episodes: EpisodeRule = field(default_factory=EpisodeRule)
    duplicate_stamps: Policy = "drop"  # a message whose stamp equals the previous one on its topic
    # A stamp older than the newest one on its topic (clock steps, multi-threaded publishers): dropped and
    # counted by default; `fail` refuses the bag.
    backward_stamps: Policy = "drop"
    non_finite_joints: Policy = "drop"  # a JointState / HandCommand holding NaN or Inf
    # Where the state's applied hand command comes from: the bridge's /bhand/command_applied, or derived from
    # the hand's joint states (`derived_hand_command`) for a bag of the raw drivers, which has no applied topic.
    hand_command_from: Literal["applied", "hand_joint_states"] = "applied"
    salvage: bool = True  # read the readable part of truncated MCAP files (and bags that fail mid-way)
    max_reorder_s: float = 1.0  # a stream this far behind the others is treated as stopped
    image_compression: Literal["lzf", "gzip", "none"] = "lzf"
    block_messages: int = 2048  # messages decoded per batch

    def validate(self) -> None:
        if not self.max_reorder_s > 0:
            raise ValueError(f"max_reorder_s must be > 0, got {self.max_reorder_s}")
        if self.block_messages < 1:
            raise ValueError(f"block_messages must be >= 1, got {self.block_messages}")


def derived_hand_command(t0_s: float, q0: np.ndarray, t1_s: float, q1: np.ndarray, spread_index: int,
                         max_velocity_rad_s: float) -> cv.HandCommandData:
    """The applied hand command stamped t1, derived from two hand joint-state samples (for bags without the
    bridge's /bhand/command_applied, e.g. recorded from the raw drivers).

    tp_msgs/HandCommand holds velocities [rad/s]: spread = the spread joint's velocity, grasp = the mean velocity
    of the finger joints (every other hand joint; positive closes), both by backward difference over the two
    samples and clipped to the hand's max_velocity_rad_s. It equals the command while the fingers move freely;
    a finger stalled on the object reads 0 where the operator still commanded closing.
    """
    v = (np.asarray(q1, dtype=np.float64) - np.asarray(q0, dtype=np.float64)) / (t1_s - t0_s)
    fingers = np.delete(v, spread_index)
    spread = float(np.clip(v[spread_index], -max_velocity_rad_s, max_velocity_rad_s))
    grasp = float(np.clip(fingers.mean() if fingers.size else 0.0, -max_velocity_rad_s, max_velocity_rad_s))
    return cv.HandCommandData(t1_s, spread, grasp)


class BagConversionError(RuntimeError):
    """A bag cannot be converted; the message names the bag, and the topic and time where known."""

    def __init__(self, bag: str, message: str, topic: str | None = None, t_s: float | None = None):
        self.bag, self.topic, self.t_s = bag, topic, t_s
        where = bag + (f": {topic}" if topic else "") + (f" at t={t_s:.6f} s" if t_s is not None else "")
        super().__init__(f"{where}: {message}")


# ----------------------------------------------------------------------------------------- one bag
class _BagConverter:
    def __init__(self, bag: BagSource, spec: CellSpec, config: ConverterConfig):
        self.bag, self.spec, self.config = bag, spec, config
        self.name = str(bag.path)
        self.store = jazzy_typestore()
        self.receive = spec.resample.stamps == "receive"
        self.resampler = Resampler(spec, max_reorder_s=config.max_reorder_s, retention_s=float("inf"))
        self.expected = expected_topics(spec, config.hand_command_from)
        self.derive_hand = config.hand_command_from == "hand_joint_states" and \
            "hand_command_applied" in self.resampler.inputs
        self._hand_prev: tuple[float, np.ndarray] | None = None
        self.derived_hand_commands = 0
        self.stats: dict[str, TopicStats] = {}
        self.rejected: dict[str, dict[str, int]] = {}
        self.decoders: dict[str, JointStateBatchDecoder] = {}
        self.handlers: dict[str, Callable] = {}
        self.modes: list[tuple[float, str]] = []  # (stamp, mode name), as read
        self.markers: list[float] = []
        self._checked_cameras: set[str] = set()
        self.read_error: str | None = None
        self._plan()

    def fail(self, message: str, topic: str | None = None, t_s: float | None = None) -> BagConversionError:
        return BagConversionError(self.name, message, topic, t_s)

    def _plan(self) -> None:
        topics = self.bag.topics
        if not topics or not any(t.count for t in topics.values()):
            raise self.fail("the bag is empty (no messages)")
        needed = {name: topic for name, topic in self.resampler.inputs.items()}
        if self.derive_hand:
            del needed["hand_command_applied"]
            needed.setdefault("hand", self.spec.hand.state.topic)
        missing = [f"{name} ({topic})" for name, topic in needed.items() if topic not in topics]
        if missing:
            hints = "".join(missing_topic_hint(self.spec, t, topics) for t in needed.values() if t not in topics)
            raise self.fail(
                f"missing required topic(s) {missing} (the bag has {sorted(topics)}); "
                f"check the recording against the cell spec {self.spec.name!r} (tools/inspect_bag.py)" + hints
            )
        for name, topic in needed.items():
            exp = self.expected[topic]
            have = topics[topic].msgtype
            if have not in exp.types:
                raise self.fail(f"{name} has type {have}, the cell spec expects {' or '.join(exp.types)}", topic)
            if not topics[topic].count:
                hint = missing_topic_hint(self.spec, topic, topics)
                raise self.fail(f"{name}: no messages on the topic{hint}", topic)
            tol = exp.gap_tolerance_s
            self.stats[topic] = TopicStats(topic, have, tol)
            if name in JOINT_SOURCES:
                self.decoders[topic] = JointStateBatchDecoder(self.spec.source_joints(name), self.store)
                self.handlers[topic] = self._joint_handler(name, topic)
            elif name == "hand_command_applied":
                self.handlers[topic] = self._hand_command_handler(topic)
            else:
                self.handlers[topic] = self._camera_handler(name.split(" ", 1)[1], topic, have)
        rule = self.config.episodes
        for extra, handler in ((rule.mode_topic, self._mode_handler), (rule.marker_topic, self._marker_handler)):
            if extra:
                if extra not in topics:
                    raise self.fail(f"the episode rule reads {extra}, which the bag does not have", extra)
                self.handlers[extra] = handler(extra)

    # ------------------------------------------------------------------------------------- handlers
    def _policy_for(self, kind: str) -> Policy:
        return {"duplicate": self.config.duplicate_stamps, "backwards": self.config.backward_stamps,
                "not_finite": self.config.non_finite_joints}.get(kind, "fail")

    def _rejections(self, topic: str, rejected: Sequence[Rejected]) -> None:
        for r in rejected:
            if self._policy_for(r.kind) == "fail":
                key = POLICY_KEYS.get(r.kind)
                how = ""
                if key:
                    flag = " (tools/convert_bags.py --backward-stamps drop)" if r.kind == "backwards" else ""
                    how = f"; the converter config says {key}: fail, set {key}: drop{flag} to drop such messages"
                raise self.fail(f"{r.input}: {r.reason}{how}", topic, r.stamp_s)
            counts = self.rejected.setdefault(topic, {})
            counts[r.kind] = counts.get(r.kind, 0) + 1

    def _joint_handler(self, source: str, topic: str):
        decoder = self.decoders[topic]
        joints = self.spec.source_joints(source)
        read = read_fields(self.spec, source) if source in self.resampler.inputs else ()
        derive = self.derive_hand and source == "hand"

        def handle(datas, logs):
            try:
                batch = decoder.decode(datas, allow_nan=True)
            except cv.MessageError as exc:
                i = getattr(exc, "index", 0)
                stamp = header_stamp_s(datas[i])
                raise self.fail(f"{exc}; the cell spec expects joints {list(joints)}", topic,
                                stamp if stamp is not None else logs[i]) from None
            arrays = {"position": batch.position, "velocity": batch.velocity, "effort": batch.effort}
            valid = np.ones(len(batch.stamps_s), dtype=bool)
            columns = {}
            for name in read:
                arr = arrays[name]
                if arr is None:
                    continue
                valid &= np.all(np.isfinite(arr), axis=1)
                for j, joint in enumerate(joints):
                    columns[joint if name == "position" else f"{joint}.{name}"] = arr[:, j]
            stats = self.stats[topic]
            stats.add_values(batch.stamps_s, columns)
            # Gaps are measured between the messages kept: the hole NaN messages leave is the gap it will be.
            stats.add(batch.stamps_s, logs, valid if read else None)
            rec = logs if self.receive else None
            if read:
                self._rejections(topic, self.resampler.push_joint_states(
                    source, batch.stamps_s, batch.position, batch.velocity, batch.effort, rec))
            if derive:
                self._derive_hand_commands(batch.stamps_s, batch.position, logs)

        return handle

    def _derive_hand_commands(self, stamps, position, logs) -> None:
        hand = self.spec.hand
        names = hand.state.joints
        spread = next((i for i, n in enumerate(names) if "spread" in n), 0)
        for t, q, log in zip(stamps.tolist(), position, logs.tolist()):
            if not np.all(np.isfinite(q)) or (self._hand_prev is not None and t <= self._hand_prev[0]):
                continue  # the hand's own stream reports these (non_finite / stamp counts)
            if self._hand_prev is not None:
                cmd = derived_hand_command(*self._hand_prev, t, q, spread, hand.max_velocity_rad_s)
                r = self.resampler.push_hand_command_applied(cmd, log if self.receive else None)
                if r is not None:
                    self._rejections(hand.state.topic, [r])
                self.derived_hand_commands += 1
            self._hand_prev = (t, np.array(q, dtype=np.float64))

    def _hand_command_handler(self, topic: str):
        def handle(datas, logs):
            stamps, values = [], []
            for data, log in zip(datas, logs):
                msg = self.store.deserialize_cdr(data, HAND_COMMAND)
                stamp = cv.stamp_to_s(msg.header.stamp)
                stamps.append(stamp)
                cmd = cv.HandCommandData(stamp, float(msg.spread_velocity_rad_s), float(msg.grasp_velocity_rad_s))
                values.append((cmd.spread_velocity_rad_s, cmd.grasp_velocity_rad_s))
                r = self.resampler.push_hand_command_applied(cmd, log if self.receive else None)
                if r is not None:
                    self._rejections(topic, [r])
            vals = np.array(values, dtype=np.float64).reshape(-1, 2)
            self.stats[topic].add_values(np.array(stamps), {"spread_velocity": vals[:, 0],
                                                            "grasp_velocity": vals[:, 1]})
            self.stats[topic].add(np.array(stamps), logs, np.all(np.isfinite(vals), axis=1))

        return handle

    def _camera_handler(self, camera: str, topic: str, msgtype: str):
        store = self.store

        def handle(datas, logs):
            stamps = []
            for data, log in zip(datas, logs):
                stamp = header_stamp_s(data)
                if stamp is None:
                    stamp = cv.stamp_to_s(store.deserialize_cdr(data, msgtype).header.stamp)
                stamps.append(stamp)

                def load(data=data, stamp=stamp):
                    try:
                        return cv.image_msg_to_rgb(store.deserialize_cdr(data, msgtype))
                    except cv.MessageError as exc:
                        raise cv.MessageError(f"{topic} at t={stamp:.6f} s: {exc}") from None

                if camera not in self._checked_cameras:
                    # Decode the first frame now: an unknown encoding fails the bag before any work is done.
                    try:
                        frame = cv.image_msg_to_rgb(store.deserialize_cdr(data, msgtype))
                    except cv.MessageError as exc:
                        raise self.fail(f"camera {camera}: {exc}", topic, stamp) from None
                    self._checked_cameras.add(camera)
                    source = frame
                else:
                    source = load
                r = self.resampler.push_image(camera, stamp, source, log if self.receive else None)
                if r is not None:
                    self._rejections(topic, [r])
            self.stats[topic].add(np.array(stamps), logs)

        return handle

    def _mode_handler(self, topic: str):
        def handle(datas, logs):
            for data, log in zip(datas, logs):
                msg = self.store.deserialize_cdr(data, "tp_msgs/msg/ArbitrationState")
                try:
                    mode = Mode(int(msg.mode)).name
                except ValueError:
                    mode = f"UNKNOWN({int(msg.mode)})"
                stamp = log if self.receive else cv.stamp_to_s(msg.header.stamp)
                self.modes.append((stamp, mode))

        return handle

    def _marker_handler(self, topic: str):
        def handle(datas, logs):
            for data, log in zip(datas, logs):
                stamp = None if self.receive else header_stamp_s(data)
                self.markers.append(log if stamp is None else stamp)

        return handle

    # ------------------------------------------------------------------------------------- the loop
    def run(self, writer: DatasetWriter) -> EpisodeAssembler:
        rng = self.bag.time_range_ns
        provenance = {
            "source_bag": self.name,
            "bag_storage": self.bag.storage,
            "bag_time_range_s": None if rng is None else [rng[0] * 1e-9, rng[1] * 1e-9],
            "salvaged": self.bag.salvaged,
            "stamps": self.spec.resample.stamps,
            "joints": self.spec.resample.joints,
            "hand_command_from": self.config.hand_command_from,
            "task": bag_task(self.bag.path),  # the simulated cell's task (None: unknown, a real recording)
        }
        self.assembler = EpisodeAssembler(self.spec, self.config.episodes, writer, provenance)
        self._mode_i = 0
        self._mode_now: str | None = None
        self._marker_i = 0
        pending: dict[str, tuple[list, list]] = {t: ([], []) for t in self.handlers}
        self._held: deque = deque()
        self._last_log_s = -np.inf
        count = 0
        try:
            for m in self.bag.messages(self.handlers):
                datas, logs = pending[m.topic]
                datas.append(m.data)
                logs.append(m.log_time_ns * 1e-9)
                self._last_log_s = logs[-1]
                count += 1
                if count >= self.config.block_messages:
                    self._process(pending)
                    count = 0
        except BagConversionError:
            raise
        except Exception as exc:  # a read error part-way (corrupt chunk, truncated sqlite page, ...)
            if not self.config.salvage:
                raise self.fail(f"read error: {type(exc).__name__}: {exc}") from None
            self.read_error = f"read error after the readable part: {type(exc).__name__}: {exc}"
        self._process(pending, flush=True)
        self.assembler.finish()
        return self.assembler

    def _process(self, pending, flush: bool = False) -> None:
        for topic, (datas, logs) in pending.items():
            if datas:
                self.handlers[topic](datas, np.array(logs))
                datas.clear()
                logs.clear()
        try:
            rule = self.config.episodes
            if not (rule.mode_topic or rule.marker_topic):
                for row in self.resampler.rows(flush=flush):
                    self.assembler.feed(row, None, False)
                return
            # Episode events (mode changes, markers) are not resampler inputs: hold the rows until the bag has
            # been read max_reorder_s past them, so every event stamped before a tick is known at that tick.
            self._held.extend(self.resampler.rows(flush=flush))
            horizon = np.inf if flush else self._last_log_s - self.config.max_reorder_s
            while self._held and self._held[0].stamp_s <= horizon:
                row = self._held.popleft()
                mode, marker = self._episode_events(row.stamp_s)
                self.assembler.feed(row, mode, marker)
        except cv.MessageError as exc:  # a frame that cannot be decoded (message names topic and time)
            raise self.fail(str(exc)) from None

    def _episode_events(self, t: float) -> tuple[str | None, bool]:
        while self._mode_i < len(self.modes) and self.modes[self._mode_i][0] <= t:
            self._mode_now = self.modes[self._mode_i][1]
            self._mode_i += 1
        marker = False
        while self._marker_i < len(self.markers) and self.markers[self._marker_i] <= t:
            marker = True
            self._marker_i += 1
        # Bounded memory: forget events already applied.
        if self._mode_i > 1024:
            del self.modes[: self._mode_i]
            self._mode_i = 0
        if self._marker_i > 1024:
            del self.markers[: self._marker_i]
            self._marker_i = 0
        return self._mode_now, marker


def convert_bag(path: str | os.PathLike, spec: CellSpec, config: ConverterConfig, part_path: str | os.PathLike) -> dict:
    """Convert one bag into a part dataset file at `part_path`; returns its report (never raises for bad input:
    a failed bag has status 'failed', an error message, and no part file)."""
    t0 = time.perf_counter()
    report: dict[str, Any] = {"bag": str(path), "status": "failed", "error": None, "demos": [], "ticks": 0}
    writer = None
    try:
        with BagSource(path, salvage=config.salvage) as bag:
            report.update(storage=bag.storage, size_bytes=bag.size_bytes, salvaged=bag.salvaged)
            conv = _BagConverter(bag, spec, config)
            writer = DatasetWriter(part_path, spec, image_compression=_compression(config))
            asm = conv.run(writer)
            report.update(
                demos=asm.demos,
                ticks=asm.ticks_written,
                dropped_ticks=asm.dropped,
                breaks=asm.breaks,
                dropped_spans=[s.to_dict() for s in asm.spans],
                dropped_spans_total=asm.span_count,
                rejected=conv.rejected,
                read_error=conv.read_error,
                skipped_ticks=conv.resampler.skipped_ticks,
                topics={t: s.to_dict() for t, s in conv.stats.items()},
                derived_hand_commands=conv.derived_hand_commands if conv.derive_hand else None,
                fast_joint_rows=sum(d.fast_rows for d in conv.decoders.values()),
                slow_joint_rows=sum(d.slow_rows for d in conv.decoders.values()),
            )
            spans = [s for s in conv.stats.values() if s.count]
            report["duration_s"] = max((s.duration_s for s in spans), default=0.0)
            if asm.demos:
                writer.close()
                report["status"] = "converted"
                report["part"] = str(part_path)
            else:
                writer.abort()
                report["status"] = "no demos"
                report["error"] = _no_demo_reason(asm)
            writer = None
    except (BagConversionError, BagError) as exc:
        report["error"] = str(exc)
    except Exception as exc:  # never let one bag take the whole run down
        report["error"] = f"{path}: internal error {type(exc).__name__}: {exc}"
        report["traceback"] = traceback.format_exc(limit=6)
    finally:
        if writer is not None:
            writer.abort()
    report["elapsed_s"] = time.perf_counter() - t0
    return report


def _compression(config: ConverterConfig) -> str | None:
    return None if config.image_compression == "none" else config.image_compression


def _no_demo_reason(asm: EpisodeAssembler) -> str:
    if asm.spans:
        s = asm.spans[0]
        return f"no complete demo: {sum(asm.dropped.values())} ticks dropped, e.g. {s.kind} at t={s.first_s:.3f} s " \
               f"({s.input}: {s.reason})"
    return "no complete tick (the streams never overlap)"


# ----------------------------------------------------------------------------------------- many bags
def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)  # one process per core already: OpenCV's own threads would only contend


def _task(args: tuple) -> dict:
    path, spec_json, config_json, part = args
    from tp_wam_bridge.config_io import from_dict

    spec = CellSpec.from_json(spec_json)
    config = from_dict(ConverterConfig, json.loads(config_json))
    return convert_bag(path, spec, config, part)


def convert_bags(
    bags: Sequence[str | os.PathLike],
    spec: CellSpec,
    out: str | os.PathLike,
    config: ConverterConfig | None = None,
    workers: int = 1,
    progress: bool = True,
    strict: bool = False,
    extra_attrs: dict | None = None,
) -> dict:
    """Convert `bags` into one dataset at `out` (and `<out stem>.summary.json` beside it); returns the summary.

    The output is written only if at least one demo was converted (and, with `strict`, no bag failed).
    """
    from tqdm import tqdm

    config = config or ConverterConfig()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    parts = Path(tempfile.mkdtemp(prefix=f".{out.name}.parts.", dir=out.parent))
    spec_json, config_json = spec.to_json(), json.dumps(to_dict(config))
    tasks = [(str(b), spec_json, config_json, str(parts / f"part_{i:05d}.hdf5")) for i, b in enumerate(bags)]
    reports: list[dict] = []
    pool = None
    writer = None
    try:
        if workers > 1 and len(tasks) > 1:
            # spawn, never fork: a fork of a process whose threads hold locks (OpenCV's pool, a test runner's
            # I/O thread) can hang in the child; it did, in cv2.setNumThreads, under pytest-xdist.
            pool = multiprocessing.get_context("spawn").Pool(min(workers, len(tasks)), initializer=_worker_init)
            results = pool.imap(_task, tasks)
        else:
            results = map(_task, tasks)
        attrs = {
            "created_by": "tools/convert_bags.py",
            "converter_version": CONVERTER_VERSION,
            "converter_config": to_dict(config),
            "source_bags": [str(b) for b in bags],
            **(extra_attrs or {}),
        }
        writer = DatasetWriter(out, spec, attrs=attrs, image_compression=_compression(config))
        bar = tqdm(total=len(tasks), unit="bag", disable=not progress, file=sys.stderr, dynamic_ncols=True)
        demos = ticks = 0
        for report in results:
            reports.append(report)
            part = report.pop("part", None)
            if part:
                with h5py.File(part, "r") as src:
                    for demo in report["demos"]:
                        demo["part_name"] = demo.pop("name")
                        demo["name"] = writer.copy_demo(src["data"][demo["part_name"]])
                Path(part).unlink(missing_ok=True)
                demos += len(report["demos"])
                ticks += report["ticks"]
            bar.set_postfix(demos=demos, ticks=ticks, failed=sum(r["status"] == "failed" for r in reports))
            bar.update(1)
        bar.close()
        # One task per dataset: a mix is refused, naming two demos that differ (TaskMismatchError).
        task = common_task([(d["name"], d) for r in reports for d in r["demos"]], str(out))
        writer.set_attr("task", "" if task is None else task)
        failed = [r for r in reports if r["status"] == "failed"]
        written = writer.num_demos > 0 and not (strict and failed)
        if written:
            writer.close()
        else:
            writer.abort()
        writer = None
    finally:
        if writer is not None:
            writer.abort()
        if pool is not None:
            pool.terminate()
            pool.join()
        shutil.rmtree(parts, ignore_errors=True)
    elapsed = time.perf_counter() - t0
    summary = _summary(reports, spec, config, out if written else None, workers, elapsed, strict)
    atomic_write_text(summary_path(out), json.dumps(summary, indent=2, default=_json_default) + "\n")
    return summary


def summary_path(out: str | os.PathLike) -> Path:
    out = Path(out)
    return out.with_name(out.stem + ".summary.json")


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot serialise {type(obj).__name__}")


def _summary(reports, spec, config, out, workers, elapsed, strict) -> dict:
    recorded = sum(r.get("duration_s", 0.0) for r in reports)
    topics: dict[str, dict] = {}
    for r in reports:
        for t, s in r.get("topics", {}).items():
            agg = topics.setdefault(t, {"type": s["type"], "count": 0, "duration_s": 0.0, "gaps": 0,
                                        "max_interval_s": 0.0, "duplicates": 0, "backwards": 0,
                                        "non_finite_messages": 0, "_intervals": 0})
            agg["count"] += s["count"]
            agg["_intervals"] += max(s["count"] - 1, 0)
            agg["duration_s"] += s["duration_s"]
            agg["gaps"] += s["gaps"]
            agg["duplicates"] += s["duplicates"]
            agg["backwards"] += s["backwards"]
            agg["non_finite_messages"] += s.get("non_finite_messages", 0)
            agg["max_interval_s"] = max(agg["max_interval_s"], s["max_interval_s"])
    for agg in topics.values():
        n = agg.pop("_intervals")
        agg["rate_hz"] = round(n / agg["duration_s"], 3) if agg["duration_s"] > 0 else None
    return {
        "output": None if out is None else str(out),
        "spec": spec.name,
        "config": to_dict(config),
        "workers": workers,
        "strict": strict,
        "bags": reports,
        "totals": {
            "bags": len(reports),
            "converted": sum(r["status"] == "converted" for r in reports),
            "failed": sum(r["status"] == "failed" for r in reports),
            "no_demos": sum(r["status"] == "no demos" for r in reports),
            "demos": sum(len(r["demos"]) for r in reports),
            "ticks": sum(r["ticks"] for r in reports),
            "recorded_s": recorded,
            "elapsed_s": elapsed,
            "realtime_factor": recorded / elapsed if elapsed > 0 else None,
        },
        "topics": topics,
    }


def format_summary(summary: dict) -> str:
    """The printed summary: one line per bag, per-topic rates and gaps, totals."""
    lines = []
    for r in summary["bags"]:
        dropped = sum(r.get("dropped_ticks", {}).values()) if r.get("dropped_ticks") else 0
        lines.append(f"{r['status']:>10}  {r['bag']}  demos {len(r['demos'])}  ticks {r['ticks']}  dropped {dropped}"
                     + (f"  salvaged: {r['salvaged']}" if r.get("salvaged") else "")
                     + (f"  {r['read_error']}" if r.get("read_error") else ""))
        if r.get("error"):
            lines.append(f"            {r['error']}")
        for topic, kinds in (r.get("rejected") or {}).items():
            parts = ", ".join(f"{n} {kind.replace('_', '-')} ({POLICY_KEYS[kind]}: drop)" if kind in POLICY_KEYS
                              else f"{n} {kind}" for kind, n in kinds.items())
            lines.append(f"            {topic}: dropped {sum(kinds.values())} message(s): {parts}")
            for col, nf in ((r.get("topics") or {}).get(topic, {}).get("non_finite") or {}).items():
                span = nf["last_s"] - nf["first_s"]
                runs = f" in {nf['runs']} runs" if nf["runs"] > 1 else ""
                lines.append(f"              NaN/Inf in {col}: {nf['messages']} message(s){runs} at "
                             f"t={nf['first_s']:.3f}..{nf['last_s']:.3f} s ({span:.3f} s)")
        if r.get("derived_hand_commands") is not None:
            lines.append(f"            applied hand command derived from the hand's joint states "
                         f"({r['derived_hand_commands']} commands; hand_command_from: hand_joint_states)")
    w = max([TOPIC_COLUMN] + [len(t) for t in summary["topics"]])
    lines.append(f"{'topic':{w}} {'type':32} {'msgs':>8} {'rate Hz':>8} {'max gap s':>9} {'gaps':>5} {'dup':>4} "
                 f"{'back':>4} {'NaN':>5}")
    for t, s in sorted(summary["topics"].items()):
        rate = f"{s['rate_hz']:8.2f}" if s["rate_hz"] is not None else f"{'-':>8}"
        lines.append(f"{t:{w}} {s['type']:32} {s['count']:8d} {rate} {s['max_interval_s']:9.4f} {s['gaps']:5d} "
                     f"{s['duplicates']:4d} {s['backwards']:4d} {s.get('non_finite_messages', 0):5d}")
    tot = summary["totals"]
    lines.append(
        f"{tot['bags']} bags: {tot['converted']} converted, {tot['failed']} failed, {tot['no_demos']} without demos; "
        f"{tot['demos']} demos, {tot['ticks']} ticks; {tot['recorded_s']:.1f} s recorded in {tot['elapsed_s']:.2f} s "
        f"({tot['realtime_factor'] or 0:.1f}x real time)"
    )
    if summary["output"]:
        lines.append(f"output: {summary['output']}")
    else:
        why = "no demo converted" + (" or a bag failed (--strict)" if summary["strict"] else "")
        lines.append(f"output: not written ({why})")
    return "\n".join(lines)


__all__ = [
    "BagConversionError", "ConverterConfig", "EpisodeRule", "NotReady", "convert_bag", "convert_bags",
    "format_summary", "summary_path", "JOINT_STATE", "IMAGE", "COMPRESSED",
]
