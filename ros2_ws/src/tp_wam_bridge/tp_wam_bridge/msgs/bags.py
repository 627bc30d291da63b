"""Write ROS 2 bags (rosbag2 format, MCAP or sqlite3) with the Jazzy type store and tp_msgs registered.

Used by the simulated demo writer and by tests that need real bags. Messages are rosbags message objects
(build them with `tp_wam_bridge.msgs.convert` and a `RosbagsFactory`). The bag is written into a temporary
folder beside the target and renamed into place on a clean close, so a crash never leaves a bag that looks
complete; the offered QoS profiles are recorded the way the rosbag2 recorder records them.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Literal

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer

from tp_wam_bridge.msgs.typestore import jazzy_typestore

QosName = Literal["default", "sensor_data", "transient_local"]
_ZERO = QosTime(0, 0)


def qos_profile(name: QosName) -> Qos:
    """The QoS a publisher of ours offers: rclpy's default, sensor-data or transient-local (depth 1)."""
    reliability = QosReliability.BEST_EFFORT if name == "sensor_data" else QosReliability.RELIABLE
    durability = QosDurability.TRANSIENT_LOCAL if name == "transient_local" else QosDurability.VOLATILE
    depth = {"default": 10, "sensor_data": 5, "transient_local": 1}[name]
    return Qos(
        QosHistory.KEEP_LAST, depth, reliability, durability, _ZERO, _ZERO, QosLiveliness.AUTOMATIC, _ZERO, False
    )


class BagWriter:
    """A rosbag2 writer that serializes messages itself and appears at `path` only when closed cleanly."""

    def __init__(self, path: str | os.PathLike, storage: Literal["mcap", "sqlite3"] = "mcap", typestore=None,
                 custom_data: dict[str, str] | None = None):
        """custom_data: string pairs for the bag's metadata.yaml (`ros2 bag info` shows them)."""
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists already; not overwriting a bag")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.typestore = typestore or jazzy_typestore()
        self._tmpdir = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        self._tmp = self._tmpdir / self.path.name
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer = Writer(self._tmp, version=9, storage_plugin=plugin)
        self._writer.open()
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(str(key), str(value))
        self._conns: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def add_topic(self, topic: str, msgtype: str, qos: QosName = "default") -> None:
        if topic in self._conns:
            raise ValueError(f"topic {topic} added twice")
        self._conns[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=[qos_profile(qos)]
        )
        self.counts[topic] = 0

    def write(self, topic: str, t_ns: int, msg: Any) -> None:
        """Write `msg` on `topic` with receive time `t_ns` [ns] (the bag's log time)."""
        conn = self._conns[topic]
        self._writer.write(conn, int(t_ns), self.typestore.serialize_cdr(msg, conn.msgtype))
        self.counts[topic] += 1

    def close(self) -> Path:
        if self._writer is None:
            return self.path
        try:
            self._writer.close()
            self._writer = None
            os.replace(self._tmp, self.path)
        finally:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Drop the partial bag; nothing appears at `path`."""
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:
                pass
            self._writer = None
        shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
