"""Fixtures of the conversion tests: real bags of the simulated cell written by BagWriter (or the mcap package)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tp_policy_node.data.synthetic_bags import SyntheticBagOptions, write_synthetic_bag


@pytest.fixture()
def make_bag(tmp_path, sim_spec):
    """make_bag(name, edit=None, spec=None, **SyntheticBagOptions fields) -> path of a new bag under tmp_path."""

    def make(name: str, edit=None, spec=None, **options) -> Path:
        opts = SyntheticBagOptions(**{"duration_s": 3.0, **options})
        return write_synthetic_bag(tmp_path / "bags" / name, spec or sim_spec, opts, edit)

    return make


def rechunk_zstd(bag: Path, compression: str = "zstd") -> None:
    """Rewrite a bag's MCAP file with zstd- (or lz4-) compressed chunks by the official `mcap` writer, as
    `ros2 bag record -s mcap --storage-preset-profile zstd_fast` stores them (metadata.yaml stays valid); lz4 is
    what rosbag2's MCAP plugin writes with `storage_config.yaml` `compression: Lz4` (and the mcap CLI's default)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    (src,) = bag.glob("*.mcap")
    tmp = src.with_suffix(".zstd.tmp")
    with open(src, "rb") as fin, open(tmp, "wb") as fout:
        reader = make_reader(fin)
        summary = reader.get_summary()
        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4}[compression]
        writer = Writer(fout, compression=kind, chunk_size=256 * 1024)
        writer.start(profile="ros2", library=f"mcap-python (tests: {compression} chunks)")
        schema_ids = {}
        for sid, schema in summary.schemas.items():
            schema_ids[sid] = writer.register_schema(schema.name, schema.encoding, schema.data)
        channel_ids = {}
        for cid, ch in summary.channels.items():
            channel_ids[cid] = writer.register_channel(ch.topic, ch.message_encoding, schema_ids[ch.schema_id],
                                                       ch.metadata)
        for _, channel, message in reader.iter_messages(log_time_order=False):
            writer.add_message(channel_ids[channel.id], message.log_time, message.data, message.publish_time)
        writer.finish()
    shutil.move(tmp, src)


@pytest.fixture()
def zstd_rechunk():
    return rechunk_zstd


def _push_bag(resampler, spec, bag, after=None) -> None:
    """Replay `bag`'s messages in log order into `resampler` the way the policy node receives them (rosbags
    messages -> tp_wam_bridge.msgs.convert -> push_*), calling `after()` after each one it pushed."""
    from tp_policy_node.data.bag_reader import BagSource
    from tp_wam_bridge.msgs import convert as cv
    from tp_wam_bridge.msgs.typestore import jazzy_typestore

    store = jazzy_typestore()
    with BagSource(bag) as src:
        for m in src.messages():
            msg = store.deserialize_cdr(bytes(m.data), m.msgtype)
            if m.topic == spec.follower.topic:
                resampler.push_joint_state("follower", cv.joint_state_to_arrays(msg, spec.follower.joints))
            elif m.topic == spec.hand.state.topic:
                resampler.push_joint_state("hand", cv.joint_state_to_arrays(msg, spec.hand.state.joints))
            elif m.topic == spec.hand.applied_topic:
                resampler.push_hand_command_applied(cv.msg_to_hand_command(msg))
            elif m.msgtype == "sensor_msgs/msg/Image":
                cam = next(c.name for c in spec.cameras if c.topic == m.topic)
                resampler.push_image(cam, cv.stamp_to_s(msg.header.stamp), cv.image_to_rgb(msg))
            else:
                continue
            if after is not None:
                after()


@pytest.fixture(scope="session")
def push_bag():
    """push_bag(resampler, spec, bag, after=None): a bag's messages into a live Resampler, as the node gets them."""
    return _push_bag

