"""The three QoS profiles of the cell's ROS graph (architecture.md), as rclpy profiles.

They mirror `tp_wam_bridge.msgs.bags.qos_profile`, which records the same profiles into bags, so a
`ros2 bag play` of a recorded demo offers what the live publishers offered.
"""

from __future__ import annotations

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)


def sensor_data() -> QoSProfile:
    """Cameras: best effort, keep last 5 (rclpy's qos_profile_sensor_data)."""
    return qos_profile_sensor_data


def reliable(depth: int = 10) -> QoSProfile:
    """Joint states, chunks, hand commands: reliable, volatile, keep last `depth`."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


def transient_local() -> QoSProfile:
    """ArbitrationState: the last sample is kept for late joiners (publisher and subscriber alike)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=1,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
    )
