"""Streaming access to recorded ROS 2 bags, whatever the recorder left behind.

Reads rosbag2 folders (metadata.yaml + MCAP or sqlite3 files, as `ros2 bag record` writes them, MCAP chunks
uncompressed, lz4 or zstd), bare `.mcap` / `.db3` files, and folders whose recorder died before writing
metadata.yaml. Messages stream in log order through rosbags; nothing loads a whole bag.

A truncated MCAP file (recorder killed, disk full, copy cut short) has no footer and no index, so rosbags
refuses it. With `salvage=True` it is read sequentially with the `mcap` package's stream reader up to the
first unreadable record: everything before the damage is kept, and `BagSource.salvaged` says what happened.
"""

from __future__ import annotations

import os
import re
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path

from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

BAG_SUFFIXES = (".mcap", ".db3")
_STAMP = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")


class BagError(RuntimeError):
    """A bag cannot be read at all; the message names the bag and the reason."""


@dataclass(frozen=True)
class TopicInfo:
    name: str
    msgtype: str
    count: int | None  # messages recorded on it (None where the bag does not say)


@dataclass(frozen=True)
class RawMessage:
    """One serialized (CDR) message with the time the recorder logged it."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes | memoryview


def header_stamp_s(data: bytes | memoryview) -> float | None:
    """The header stamp [s] of a CDR message whose first field is a std_msgs/Header, read without deserializing.

    Every stamped message type of the cell starts with its header, so the stamp sits right after the 4-byte
    CDR encapsulation header. None if the buffer is too short or not CDR.
    """
    if len(data) < 12 or data[0] != 0:
        return None
    if data[1] == 1:
        sec, nanosec = _STAMP.unpack_from(data, 4)
    elif data[1] == 0:
        sec, nanosec = _STAMP_BE.unpack_from(data, 4)
    else:
        return None
    return sec + nanosec * 1e-9


def find_bags(paths: Collection[str | os.PathLike]) -> list[Path]:
    """Expand command-line arguments into bags: a bag folder or file stays; a folder of bags gives its bags."""
    found: list[Path] = []
    for arg in paths:
        p = Path(arg)
        if not p.exists():
            raise BagError(f"{p}: no such file or folder")
        if _is_bag(p):
            found.append(p)
            continue
        if not p.is_dir():
            raise BagError(f"{p}: not a bag (expected a rosbag2 folder, a .mcap or a .db3 file)")
        inner = sorted(_walk_bags(p))
        if not inner:
            raise BagError(f"{p}: no bags inside (rosbag2 folders, .mcap or .db3 files)")
        found.extend(inner)
    seen, unique = set(), []
    for p in found:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(p)
    return unique


def _is_bag(p: Path) -> bool:
    if p.is_file():
        return p.suffix in BAG_SUFFIXES
    if not p.is_dir():
        return False
    return (p / "metadata.yaml").exists() or any(c.suffix in BAG_SUFFIXES and c.is_file() for c in p.iterdir())


def _walk_bags(root: Path) -> Iterator[Path]:
    for child in sorted(root.iterdir()):
        if child.name.startswith("."):
            continue  # temporary folders of writers in progress
        if _is_bag(child):
            yield child
        elif child.is_dir():
            yield from _walk_bags(child)


class BagSource:
    """One bag opened for streaming. Use as a context manager; `messages()` may be called more than once."""

    def __init__(self, path: str | os.PathLike, salvage: bool = True):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag")
        self.salvaged: str | None = None  # why only the readable part is used (None: the whole bag is readable)
        self.size_bytes = _size(self.path)
        self._reader: Reader | None = None
        self._salvage_files: list[Path] = []
        self.topics: dict[str, TopicInfo] = {}
        self.storage = "mcap"
        files = self._storage_files()
        self.storage = "sqlite3" if files and files[0].suffix == ".db3" else "mcap"
        target = self.path if (self.path.is_file() or (self.path / "metadata.yaml").exists()) else None
        if target is None:
            if len(files) != 1:
                raise BagError(
                    f"{self.path}: no metadata.yaml and {len(files)} storage files; "
                    "run `ros2 bag reindex` on it, or convert the files one by one"
                )
            target = files[0]
        try:
            self._reader = Reader(target)
            self._reader.open()
        except (ReaderError, FileNotFoundError, OSError, KeyError, ValueError) as exc:
            self._reader = None
            mcaps = [f for f in files if f.suffix == ".mcap"]
            if not (salvage and mcaps):
                raise BagError(f"{self.path}: cannot open the bag: {exc}") from None
            self._salvage_files = mcaps
            self.salvaged = f"unreadable index ({exc}); reading the MCAP data sequentially"
            self.topics = self._scan_salvage_topics()
            return
        except Exception as exc:  # sqlite3.DatabaseError and other storage-level failures
            self._reader = None
            raise BagError(f"{self.path}: cannot open the bag: {type(exc).__name__}: {exc}") from None
        for topic, info in self._reader.topics.items():
            self.topics[topic] = TopicInfo(topic, info.msgtype or "", info.msgcount)

    def _storage_files(self) -> list[Path]:
        if self.path.is_file():
            return [self.path]
        files = [f for f in self.path.iterdir() if f.suffix in BAG_SUFFIXES and f.is_file()]
        # Split recordings are name_0, name_1, ..., name_10: order by the number, not the text.
        return sorted(files, key=lambda f: [int(x) if x.isdigit() else x for x in re.split(r"(\d+)", f.stem)])

    @property
    def message_count(self) -> int | None:
        counts = [t.count for t in self.topics.values()]
        return None if any(c is None for c in counts) else sum(counts)

    @property
    def time_range_ns(self) -> tuple[int, int] | None:
        """(first, last) log time [ns] where the index says; None for a salvaged bag."""
        if self._reader is None or not self._reader.message_count:
            return None
        return self._reader.start_time, self._reader.end_time - 1

    def messages(self, topics: Collection[str] | None = None) -> Iterator[RawMessage]:
        """Messages of `topics` (all if None) in log order, streamed."""
        wanted = set(self.topics) if topics is None else set(topics) & set(self.topics)
        if not wanted:
            return
        if self._reader is not None:
            files = self._storage_files()
            if self.storage == "mcap" and not self._reader.compression_mode and all(
                f.suffix == ".mcap" for f in files
            ):
                for path in files:
                    yield from _fast_mcap_messages(path, wanted)
                return
            conns = [c for c in self._reader.connections if c.topic in wanted]
            for conn, t_ns, data in self._reader.messages(connections=conns):
                yield RawMessage(conn.topic, conn.msgtype, t_ns, data)
            return
        for path in self._salvage_files:
            yield from self._salvage_messages(path, wanted)

    # ------------------------------------------------------------------------------- salvage of truncated MCAP
    def _records(self, path: Path, on_error):
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, str]] = {}
        with open(path, "rb") as f:
            reader = StreamReader(f, skip_magic=False, record_size_limit=1 << 30)
            try:
                for rec in reader.records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                    elif isinstance(rec, Message) and rec.channel_id in channels:
                        yield channels[rec.channel_id], rec
            except Exception as exc:  # truncation shows up as EndOfFile, struct, zstd or lz4 errors
                on_error(f.tell(), exc)

    def _scan_salvage_topics(self) -> dict[str, TopicInfo]:
        counts: dict[str, list] = {}
        problems: list[str] = []
        for path in self._salvage_files:
            def note(offset, exc, path=path):
                size = path.stat().st_size
                problems.append(f"{path.name}: stopped at byte {offset} of {size} ({type(exc).__name__})")

            for (topic, msgtype), _ in self._records(path, note):
                entry = counts.setdefault(topic, [msgtype, 0])
                entry[1] += 1
        if problems:
            self.salvaged += "; " + "; ".join(problems)
        if not counts:
            raise BagError(f"{self.path}: truncated MCAP with no readable message ({self.salvaged})")
        return {t: TopicInfo(t, m, n) for t, (m, n) in counts.items()}

    def _salvage_messages(self, path: Path, wanted: set[str]) -> Iterator[RawMessage]:
        for (topic, msgtype), rec in self._records(path, lambda offset, exc: None):
            if topic in wanted:
                yield RawMessage(topic, msgtype, rec.log_time, rec.data)

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            finally:
                self._reader = None

    def __enter__(self) -> "BagSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _fast_mcap_messages(path: Path, wanted: set[str]) -> Iterator[RawMessage]:
    """Messages of an MCAP file whose index rosbags has validated, chunk by chunk, without per-record objects.

    rosbags (and the `mcap` package) turn every record into Python objects, the skipped topics and the
    per-message index records too, which dominates conversion time at 500 Hz. Here the records are framed
    with struct on a memoryview (MCAP format spec: opcode u8, length u64, body) and message payloads are
    zero-copy slices of the decompressed chunk. Chunks come in file order, which the recorder writes in
    receive order; messages inside a chunk are sorted by log time.
    """
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    keep: set[int] = set()

    def schema(buf, pos):
        (sid,) = _U16.unpack_from(buf, pos)
        (n,) = _U32.unpack_from(buf, pos + 2)
        schemas[sid] = bytes(buf[pos + 6 : pos + 6 + n]).decode()

    def channel(buf, pos):
        cid, sid = struct.unpack_from("<HH", buf, pos)
        (n,) = _U32.unpack_from(buf, pos + 4)
        topic = bytes(buf[pos + 8 : pos + 8 + n]).decode()
        channels[cid] = (topic, schemas.get(sid, ""))
        if topic in wanted:
            keep.add(cid)

    def records(buf, pos, end):
        """(op, body offset, body length) of the records in buf[pos:end]."""
        while pos + 9 <= end:
            op = buf[pos]
            (length,) = _U64.unpack_from(buf, pos + 1)
            yield op, pos + 9, length
            pos += 9 + length

    with open(path, "rb") as f:
        head = f.read(8)
        if head != b"\x89MCAP0\r\n":
            raise BagError(f"{path}: not an MCAP file")
        while True:
            top = f.read(9)
            if len(top) < 9:
                return
            op = top[0]
            (length,) = _U64.unpack_from(top, 1)
            if op == 0x06:  # chunk
                body = memoryview(f.read(length))
                (csize,) = _U32.unpack_from(body, 28)
                compression = bytes(body[32 : 32 + csize]).decode()
                (usize,) = _U64.unpack_from(body, 16)
                (rlen,) = _U64.unpack_from(body, 32 + csize)
                data = body[40 + csize : 40 + csize + rlen]
                buf = memoryview(_decompress(compression, data, usize))
                out = []
                for rop, b, n in records(buf, 0, len(buf)):
                    if rop == 0x05:
                        cid, _, log_ns, _ = _MSG_HEAD.unpack_from(buf, b)
                        if cid in keep:
                            out.append((log_ns, cid, buf[b + 22 : b + n]))
                    elif rop == 0x03:
                        schema(buf, b)
                    elif rop == 0x04:
                        channel(buf, b)
                if any(out[i][0] > out[i + 1][0] for i in range(len(out) - 1)):
                    out.sort(key=lambda m: m[0])
                for log_ns, cid, payload in out:
                    topic, msgtype = channels[cid]
                    yield RawMessage(topic, msgtype, log_ns, payload)
            elif op in (0x03, 0x04, 0x05):
                body = memoryview(f.read(length))
                if op == 0x03:
                    schema(body, 0)
                elif op == 0x04:
                    channel(body, 0)
                else:
                    cid, _, log_ns, _ = _MSG_HEAD.unpack_from(body, 0)
                    if cid in keep:
                        topic, msgtype = channels[cid]
                        yield RawMessage(topic, msgtype, log_ns, body[22:])
            elif op in (0x02, 0x0F):  # footer, data end: the summary section follows
                return
            else:
                f.seek(length, 1)


def _decompress(compression: str, data, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise BagError(f"unsupported MCAP chunk compression {compression!r}")


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(f.stat().st_size for f in path.iterdir() if f.is_file())
