"""Fast decoding of many serialized sensor_msgs/JointState at once (500 Hz streams dominate bag conversion).

A driver publishes the same joint names and frame id in every message, so consecutive CDR buffers share one
byte layout: only the stamp and the values change. Buffers of one layout are stacked into a (n, bytes) array
and the stamps and value columns are read as strided numpy views, checked against the layout's template byte
for byte (names, frame id, array lengths). Anything else (another layout, big-endian CDR, a malformed
buffer) goes through rosbags' deserializer and `joint_state_to_arrays`, which also produce the error
messages. Both paths give the same numbers; tests compare them.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from tp_wam_bridge.msgs.convert import MessageError, joint_state_to_arrays

_U32 = struct.Struct("<I")
JOINT_STATE = "sensor_msgs/msg/JointState"


@dataclass(frozen=True)
class JointBatch:
    """Decoded JointStates, joints in the requested order; velocity/effort None where messages carry none."""

    stamps_s: np.ndarray  # (n,) header stamps
    position: np.ndarray  # (n, J)
    velocity: np.ndarray | None
    effort: np.ndarray | None
    index: np.ndarray  # (n,) position of each row in the input list


@dataclass(frozen=True)
class _Layout:
    size: int
    fixed_end: int  # bytes [12, fixed_end) are the frame id and the names (identical in every message)
    arrays: tuple[tuple[int, int, int], ...]  # (offset of the length word, offset of the first value, count)
    columns: np.ndarray  # indices of the requested joints among the message's names
    names: tuple[str, ...]


def _align(pos: int, n: int) -> int:
    # CDR aligns relative to the end of the 4-byte encapsulation header.
    return pos + (-(pos - 4)) % n


def parse_layout(data: bytes | memoryview, wanted: Sequence[str]) -> _Layout | None:
    """The byte layout of one little-endian CDR JointState, or None if it is not one we can read fast."""
    buf = memoryview(data)
    if len(buf) < 16 or buf[0] != 0 or buf[1] != 1:
        return None
    try:
        pos = 12
        (n,) = _U32.unpack_from(buf, pos)
        pos += 4 + n
        pos = _align(pos, 4)
        (count,) = _U32.unpack_from(buf, pos)
        pos += 4
        names = []
        for _ in range(count):
            pos = _align(pos, 4)
            (n,) = _U32.unpack_from(buf, pos)
            pos += 4
            names.append(bytes(buf[pos : pos + n - 1]).decode())
            pos += n
        pos = _align(pos, 4)
        fixed_end = pos
        arrays = []
        for _ in range(3):
            pos = _align(pos, 4)
            length_at = pos
            (c,) = _U32.unpack_from(buf, pos)
            pos += 4
            if c:
                pos = _align(pos, 8)
            arrays.append((length_at, pos, c))
            pos += 8 * c
    except (struct.error, UnicodeDecodeError):
        return None
    if pos != len(buf) or len(set(names)) != len(names):
        return None
    index = {nm: i for i, nm in enumerate(names)}
    if any(w not in index for w in wanted) or arrays[0][2] != len(names):
        return None  # the slow path raises the precise error
    if any(c not in (0, len(names)) for _, _, c in arrays[1:]):
        return None
    cols = np.array([index[w] for w in wanted], dtype=np.intp)
    return _Layout(len(buf), fixed_end, tuple(arrays), cols, tuple(names))


class JointStateBatchDecoder:
    """Decode lists of serialized JointStates of one topic into arrays of the requested joints."""

    def __init__(self, wanted: Sequence[str], typestore):
        self.wanted = tuple(wanted)
        self.typestore = typestore
        self._layouts: dict[int, _Layout] = {}  # by message size
        self._template: dict[int, np.ndarray] = {}
        self.fast_rows = 0
        self.slow_rows = 0

    def decode(self, datas: Sequence[bytes | memoryview], allow_nan: bool = True) -> JointBatch:
        """Decode `datas`; raises MessageError (with the message's index as `.index`) for a message that cannot be
        read or lacks a requested joint. NaN values are returned as they are when `allow_nan`."""
        n = len(datas)
        j = len(self.wanted)
        stamps = np.empty(n)
        fields = [np.empty((n, j)) for _ in range(3)]
        present = np.zeros((n, 3), dtype=bool)
        by_size: dict[int, list[int]] = {}
        for i, d in enumerate(datas):
            by_size.setdefault(len(d), []).append(i)
        slow: list[int] = []
        for size, rows in by_size.items():
            layout = self._layouts.get(size)
            if layout is None:
                layout = parse_layout(datas[rows[0]], self.wanted)
                if layout is None:
                    slow.extend(rows)
                    continue
                self._layouts[size] = layout
                self._template[size] = np.frombuffer(bytes(datas[rows[0]]), dtype=np.uint8)
            block = np.frombuffer(b"".join(bytes(datas[i]) for i in rows), dtype=np.uint8).reshape(len(rows), size)
            tmpl = self._template[size]
            check = [slice(0, 4), slice(12, layout.fixed_end)] + [slice(a, a + 4) for a, _, _ in layout.arrays]
            same = np.ones(len(rows), dtype=bool)
            for sl in check:
                same &= np.all(block[:, sl] == tmpl[sl], axis=1)
            rows_arr = np.asarray(rows)
            good = rows_arr[same]
            slow.extend(rows_arr[~same].tolist())
            if not len(good):
                continue
            block = block[same]
            sec = block[:, 4:8].copy().view("<i4").reshape(-1).astype(np.float64)
            nsec = block[:, 8:12].copy().view("<u4").reshape(-1).astype(np.float64)
            stamps[good] = sec + nsec * 1e-9
            for k, (_, start, count) in enumerate(layout.arrays):
                if count:
                    vals = block[:, start : start + 8 * count].copy().view("<f8")
                    fields[k][good] = vals[:, layout.columns]
                    present[good, k] = True
            self.fast_rows += len(good)
        for i in sorted(slow):
            try:
                msg = self.typestore.deserialize_cdr(bytes(datas[i]), JOINT_STATE)
                sample = joint_state_to_arrays(msg, self.wanted, allow_nan=True)
            except MessageError as exc:
                exc.index = i
                raise
            except Exception as exc:  # a buffer rosbags cannot parse at all
                err = MessageError(f"JointState cannot be deserialized: {type(exc).__name__}: {exc}")
                err.index = i
                raise err from None
            stamps[i] = sample.stamp_s
            for k, arr in enumerate((sample.position, sample.velocity, sample.effort)):
                if arr is not None:
                    fields[k][i] = arr
                    present[i, k] = True
            self.slow_rows += 1
        out = []
        for k in range(3):
            out.append(fields[k] if present[:, k].all() else None)
        if not allow_nan:
            bad = ~np.all(np.isfinite(fields[0]), axis=1)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                err = MessageError(f"JointState position is not finite for joints "
                                   f"{[self.wanted[c] for c in np.flatnonzero(~np.isfinite(fields[0][i]))]}")
                err.index = i
                raise err
        return JointBatch(stamps, out[0], out[1], out[2], np.arange(n))
