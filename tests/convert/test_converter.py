"""Bag conversion on real bags: storage formats, compressed transport, workers, provenance, episode rules."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from tp_policy_node.data.converter import ConverterConfig, convert_bags, summary_path
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.episodes import EpisodeRule
from tp_policy_node.data.synthetic_bags import follower_q, replace_fields
from tp_wam_bridge.config_io import to_dict
from tp_wam_bridge.modes import Mode

T0 = 1_700_000_000.0


def _load(path):
    with DatasetFile(path) as ds:
        return ds.attrs, [ds.load_demo(n) for n in ds.demo_names], ds.spec


def test_mcap_sqlite_zstd_and_lz4_chunks_give_the_same_dataset(make_bag, zstd_rechunk, tmp_path, sim_spec):
    from mcap.reader import make_reader

    mcap = make_bag("mcap")
    sqlite = make_bag("sqlite", storage="sqlite3")
    zstd = make_bag("zstd")
    zstd_rechunk(zstd)
    lz4 = make_bag("lz4")
    zstd_rechunk(lz4, "lz4")  # rosbags' MCAP reader imports lz4 (requirements.txt lists it)
    for bag, kind in ((zstd, "zstd"), (lz4, "lz4")):
        with open(next(bag.glob("*.mcap")), "rb") as f:
            chunks = make_reader(f).get_summary().chunk_indexes
        assert chunks and {c.compression for c in chunks} == {kind}
    results = {}
    for name, bag in (("mcap", mcap), ("sqlite", sqlite), ("zstd", zstd), ("lz4", lz4)):
        s = convert_bags([bag], sim_spec, tmp_path / f"{name}.hdf5", progress=False)
        assert s["totals"]["converted"] == 1, s["bags"][0]["error"]
        results[name] = _load(tmp_path / f"{name}.hdf5")
    attrs, demos, spec = results["mcap"]
    assert spec == sim_spec and json.loads(attrs["converter_config"]) == to_dict(ConverterConfig())
    (demo,) = demos
    assert len(demo) == 29  # 3 s bag: ticks 0.1 .. 2.9 s (0.0 precedes the first jittered follower state)
    t = demo.timestamps_s
    np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-6)
    # The follower columns are the synthetic trajectory at the ticks (interpolated from 500 Hz, < 1e-5 rad off).
    np.testing.assert_allclose(demo.obs["follower_joint_pos"], follower_q(t - T0), atol=2e-5)
    assert demo.obs["front_image"].shape == (29, 72, 108, 3) and demo.obs["hand_joint_pos"].shape == (29, 4)
    prov = demo.provenance
    assert prov["source_bag"] == str(mcap) and prov["t_start_s"] == t[0] and prov["ticks"] == 29
    assert prov["dropped_ticks_before"] == 1 and prov["bag_time_range_s"][0] < t[0]
    for other in ("sqlite", "zstd", "lz4"):
        (d,) = results[other][1]
        for key in demo.obs:
            np.testing.assert_array_equal(d.obs[key], demo.obs[key])
    summary = json.loads(summary_path(tmp_path / "zstd.hdf5").read_text())
    rates = {t: s["rate_hz"] for t, s in summary["topics"].items()}
    assert abs(rates["/follower/joint_states"] - 500) < 2 and abs(rates["/cameras/front/image_raw"] - 30) < 0.5


def test_compressed_cameras_and_parallel_workers(make_bag, tmp_path, sim_spec):
    cams = tuple(dataclasses.replace(c, transport="compressed", topic=c.topic + "/compressed")
                 for c in sim_spec.cameras)
    spec = dataclasses.replace(sim_spec, cameras=cams)
    bags = [make_bag(f"jpeg_{i}", spec=spec, seed=i, duration_s=2.0) for i in range(3)]
    one = convert_bags(bags, spec, tmp_path / "w1.hdf5", progress=False, workers=1)
    two = convert_bags(bags, spec, tmp_path / "w2.hdf5", progress=False, workers=2)
    assert one["totals"]["demos"] == two["totals"]["demos"] == 3
    _, d1, _ = _load(tmp_path / "w1.hdf5")
    _, d2, _ = _load(tmp_path / "w2.hdf5")
    for a, b in zip(d1, d2):
        assert a.provenance == b.provenance
        for key in a.obs:
            np.testing.assert_array_equal(a.obs[key], b.obs[key])
    assert [d.provenance["source_bag"] for d in d2] == [str(b) for b in bags]
    assert d1[0].obs["front_image"].std() > 10  # real JPEG frames decoded, not blanks
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "temporary part files left behind"


def test_episode_rules_split_on_markers_and_modes(make_bag, tmp_path, sim_spec):
    def hold_phase(topic, i, stamp, msg):  # the operator paused in HOLD between 1.0 and 1.6 s
        if topic == sim_spec.topics.arbitration and 0.95 <= stamp - T0 < 1.55:
            return replace_fields(msg, mode=int(Mode.HOLD))
        return msg

    bag = make_bag("modes", edit=hold_phase, duration_s=4.0)
    rule = EpisodeRule(mode_topic=sim_spec.topics.arbitration, keep_modes=("TELEOP",), min_demo_s=0.5)
    s = convert_bags([bag], sim_spec, tmp_path / "modes.hdf5", ConverterConfig(episodes=rule), progress=False)
    rep = s["bags"][0]
    assert s["totals"]["demos"] == 2 and rep["dropped_ticks"]["excluded"] == 6
    _, demos, _ = _load(tmp_path / "modes.hdf5")
    assert demos[0].timestamps_s[-1] - T0 < 0.95 and demos[1].timestamps_s[0] - T0 > 1.55
    assert demos[1].provenance["episode"] == 1

    bag2 = make_bag("markers")
    rule2 = EpisodeRule(marker_topic=sim_spec.topics.arbitration, min_demo_s=0.0)
    s2 = convert_bags([bag2], sim_spec, tmp_path / "mk.hdf5", ConverterConfig(episodes=rule2), progress=False)
    # Arbitration is published at 10 Hz, one message per tick: every tick is its own episode.
    assert s2["totals"]["demos"] >= 25
