"""Real rosbag2 bags (MCAP and sqlite3) holding every message type of the cell, read back with rosbags."""

from __future__ import annotations

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.bags import BagWriter


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_with_every_type_round_trips(tmp_path, typestore, storage):
    f = cv.RosbagsFactory(typestore)
    chunk = cv.ChunkData(1.0, ("a", "b"), np.arange(6.0).reshape(3, 2), 0.1, 1, 2, sequence=7)
    msgs = {
        "/follower/joint_states": ("sensor_msgs/msg/JointState", "default",
                                   cv.arrays_to_joint_state(f, 1.0, ["a", "b"], np.array([0.5, -0.5]))),
        "/cameras/front/image_raw": ("sensor_msgs/msg/Image", "sensor_data",
                                     cv.rgb_to_image(f, 1.0, np.full((4, 5, 3), 77, np.uint8))),
        "/cameras/front/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", "sensor_data",
                                                cv.rgb_to_compressed(f, 1.0, np.zeros((8, 8, 3), np.uint8), "png")),
        "/tp/action_chunk": ("tp_msgs/msg/ActionChunk", "default", cv.chunk_to_msg(f, chunk)),
        "/bhand/command_applied": ("tp_msgs/msg/HandCommand", "default",
                                   cv.hand_command_to_msg(f, cv.HandCommandData(1.0, 0.1, -0.2))),
        "/tp/arbitration": ("tp_msgs/msg/ArbitrationState", "transient_local",
                            cv.arbitration_to_msg(f, cv.ArbitrationData(1.0, Mode.POLICY, Mode.POLICY, "ok", 0.5))),
    }
    path = tmp_path / "demo_bag"
    with BagWriter(path, storage=storage, typestore=typestore) as bag:
        for topic, (msgtype, qos, msg) in msgs.items():
            bag.add_topic(topic, msgtype, qos)
            bag.write(topic, 1_000_000_000, msg)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "temporary folder left behind"

    with Reader(path) as reader:
        seen = {}
        for conn, t_ns, raw in reader.messages():
            seen[conn.topic] = typestore.deserialize_cdr(raw, conn.msgtype)
            assert t_ns == 1_000_000_000
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert set(seen) == set(msgs)
    assert cv.msg_to_chunk(seen["/tp/action_chunk"]).sequence == 7
    assert cv.image_to_rgb(seen["/cameras/front/image_raw"])[0, 0, 0] == 77
    assert cv.msg_to_arbitration(seen["/tp/arbitration"]).mode is Mode.POLICY
    assert qos["/tp/arbitration"][0].durability.name == "TRANSIENT_LOCAL"
    assert qos["/cameras/front/image_raw"][0].reliability.name == "BEST_EFFORT"


def test_aborted_bag_leaves_nothing(tmp_path, typestore):
    path = tmp_path / "broken"
    with pytest.raises(RuntimeError):
        with BagWriter(path, typestore=typestore) as bag:
            bag.add_topic("/x", "tp_msgs/msg/HandCommand")
            raise RuntimeError("simulated crash")
    assert list(tmp_path.iterdir()) == []
