"""Bad recordings: each refused or repaired with a clear message naming the bag, topic and time, and never a
corrupt or half-written output."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tp_policy_node.data.converter import ConverterConfig, convert_bags, format_summary
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.episodes import EpisodeRule
from tp_policy_node.data.synthetic_bags import replace_fields, restamp
from tp_wam_bridge.msgs.bags import BagWriter

T0 = 1_700_000_000.0
FOLLOWER = "/follower/joint_states"


def _convert(bags, spec, out, **config):
    episodes = config.pop("episodes", EpisodeRule())
    return convert_bags(bags, spec, out, ConverterConfig(episodes=episodes, **config), progress=False)


def _one(summary):
    (rep,) = summary["bags"]
    return rep


def test_missing_required_topic(make_bag, tmp_path, sim_spec):
    bag = make_bag("no_wrist", edit=lambda topic, i, t, m: None if "wrist" in topic else m)
    s = _convert([bag], sim_spec, tmp_path / "ds.hdf5")
    rep = _one(s)
    assert rep["status"] == "failed" and str(bag) in rep["error"]
    assert "/cameras/wrist/image_raw" in rep["error"] and "camera wrist: no messages" in rep["error"]
    assert s["output"] is None and not (tmp_path / "ds.hdf5").exists()


def test_joint_names_not_matching_the_spec(make_bag, tmp_path, sim_spec):
    def rename(topic, i, t, msg):
        if topic == FOLLOWER and i >= 400:
            return replace_fields(msg, name=[n.replace("wam_j7", "j7") for n in msg.name])
        return msg

    rep = _one(_convert([make_bag("names", edit=rename)], sim_spec, tmp_path / "ds.hdf5"))
    assert rep["status"] == "failed"
    assert FOLLOWER in rep["error"] and "lacks joints ['wam_j7']" in rep["error"] and "t=1700000000.8" in rep["error"]


def test_backwards_stamps_are_dropped_by_default_or_fail_duplicates_are_dropped_and_counted(make_bag, tmp_path,
                                                                                            sim_spec):
    def backwards(topic, i, t, msg):
        return restamp(msg, t - 0.5) if topic == FOLLOWER and i == 700 else msg

    bag = make_bag("back", edit=backwards)
    s = _convert([bag], sim_spec, tmp_path / "a0.hdf5")
    rep = _one(s)
    assert rep["status"] == "converted" and len(rep["demos"]) == 1 and rep["rejected"][FOLLOWER] == {"backwards": 1}
    # One stamp 0.5 s back is no 0.5 s gap (intervals run between the messages kept).
    assert rep["topics"][FOLLOWER]["backwards"] == 1 and rep["topics"][FOLLOWER]["gaps"] == 0
    assert rep["topics"][FOLLOWER]["max_interval_s"] < 0.01
    text = format_summary(s)
    assert f"{FOLLOWER}: dropped 1 message(s): 1 backwards (backward_stamps: drop)" in text
    rep = _one(_convert([bag], sim_spec, tmp_path / "a.hdf5", backward_stamps="fail"))
    assert rep["status"] == "failed" and "stamp goes back" in rep["error"] and FOLLOWER in rep["error"]
    assert "t=1700000000.9" in rep["error"]  # the offending stamp, 1.4 s - 0.5 s
    assert "backward_stamps: fail, set backward_stamps: drop" in rep["error"]
    assert "--backward-stamps drop" in rep["error"]

    def duplicate(topic, i, t, msg):
        return [msg, msg] if topic == FOLLOWER and i % 100 == 5 else msg

    rep = _one(_convert([make_bag("dup", edit=duplicate)], sim_spec, tmp_path / "b.hdf5"))
    assert rep["status"] == "converted" and rep["rejected"][FOLLOWER] == {"duplicate": 15}
    assert rep["topics"][FOLLOWER]["duplicates"] == 15
    rep = _one(_convert([make_bag("dup2", edit=duplicate)], sim_spec, tmp_path / "c.hdf5", duplicate_stamps="fail"))
    assert rep["status"] == "failed" and "duplicated stamp" in rep["error"] and "duplicate_stamps: fail" in rep["error"]


def test_gap_splits_or_drops_and_is_reported(make_bag, tmp_path, sim_spec):
    def gap(topic, i, t, msg):  # 300 ms without the front camera from 1.2 s
        return None if topic == "/cameras/front/image_raw" and 1.2 <= t - T0 < 1.5 else msg

    bag = make_bag("gap", edit=gap)
    split = _one(_convert([bag], sim_spec, tmp_path / "split.hdf5", episodes=EpisodeRule(min_demo_s=0.5)))
    assert split["status"] == "converted" and len(split["demos"]) == 2
    assert split["dropped_ticks"]["gap"] == 2  # ticks 1.3 and 1.4 s: the newest frame is > 0.1 s old
    (span,) = [s for s in split["dropped_spans"] if s["kind"] == "gap"]
    assert span["input"] == "camera front" and "stale" in span["reason"]
    assert span["t_start_s"] - T0 == pytest.approx(1.3)
    assert split["demos"][1]["starts"].startswith("after gap: camera front")
    drop = _one(_convert([bag], sim_spec, tmp_path / "drop.hdf5", episodes=EpisodeRule(on_gap="drop")))
    assert drop["status"] == "no demos" and drop["dropped_ticks"]["episode_dropped"] > 20
    assert not (tmp_path / "drop.hdf5").exists()


def test_truncated_mcap_is_salvaged_or_skipped_and_the_run_goes_on(make_bag, tmp_path, sim_spec):
    good = make_bag("good", duration_s=2.0)
    cut = make_bag("cut", duration_s=4.0)
    (mcap,) = cut.glob("*.mcap")
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.6)])  # recorder killed: no footer, no index, a torn chunk
    empty = tmp_path / "bags" / "empty"
    with BagWriter(empty) as w:
        w.add_topic(FOLLOWER, "sensor_msgs/msg/JointState")
    s = _convert([good, cut, empty], sim_spec, tmp_path / "ds.hdf5")
    reps = {r["bag"]: r for r in s["bags"]}
    assert reps[str(cut)]["status"] == "converted"
    assert "reading the MCAP data sequentially" in reps[str(cut)]["salvaged"]
    assert 10 < reps[str(cut)]["ticks"] < 30  # about 60 % of 4 s
    assert reps[str(empty)]["status"] == "failed" and "empty" in reps[str(empty)]["error"]
    with DatasetFile(tmp_path / "ds.hdf5") as ds:
        assert len(ds.demo_names) == 2
        assert ds.load_demo("demo_1").provenance["salvaged"].startswith("unreadable index")
    s = _convert([cut], sim_spec, tmp_path / "strict.hdf5", salvage=False)
    assert _one(s)["status"] == "failed" and "cannot open the bag" in _one(s)["error"] and s["output"] is None


def test_unknown_image_encoding(make_bag, tmp_path, sim_spec):
    rep = _one(_convert([make_bag("enc", image_encoding="bayer_rggb8")], sim_spec, tmp_path / "ds.hdf5"))
    assert rep["status"] == "failed" and "bayer_rggb8" in rep["error"] and "/cameras/" in rep["error"]
    assert "t=1700000000.0" in rep["error"]


def test_nan_joint_states_are_dropped_or_fail(make_bag, tmp_path, sim_spec):
    def nan(topic, i, t, msg):
        if topic == FOLLOWER and 600 <= i < 603:
            return replace_fields(msg, position=np.full(7, np.nan))
        return msg

    rep = _one(_convert([make_bag("nan", edit=nan)], sim_spec, tmp_path / "a.hdf5"))
    assert rep["status"] == "converted" and rep["rejected"][FOLLOWER] == {"not_finite": 3}
    with DatasetFile(tmp_path / "a.hdf5") as ds:
        assert np.all(np.isfinite(ds.load_demo("demo_0").obs["follower_joint_pos"]))
    rep = _one(_convert([make_bag("nan2", edit=nan)], sim_spec, tmp_path / "b.hdf5", non_finite_joints="fail"))
    assert rep["status"] == "failed" and "NaN or Inf" in rep["error"] and "t=1700000001.2" in rep["error"]


def test_failed_bag_never_corrupts_the_output(make_bag, tmp_path, sim_spec):
    good = make_bag("good", duration_s=2.0)
    bad = make_bag("bad", edit=lambda topic, i, t, m: restamp(m, t - 1) if topic == FOLLOWER and i == 900 else m)
    out = tmp_path / "ds.hdf5"
    refuse = ConverterConfig(backward_stamps="fail")
    s = convert_bags([good, bad], sim_spec, out, refuse, progress=False, strict=True)
    assert s["output"] is None and not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bags", "ds.summary.json"]
    s = convert_bags([good, bad], sim_spec, out, refuse, progress=False)
    with DatasetFile(out) as ds:
        assert [ds.load_demo(n).provenance["source_bag"] for n in ds.demo_names] == [str(good)]
    assert s["totals"] == {**s["totals"], "converted": 1, "failed": 1}


def test_wrong_message_type_and_config_errors(make_bag, tmp_path, sim_spec):
    cams = tuple(dataclasses.replace(c, transport="compressed", topic=c.topic + "/compressed")
                 if c.name == "front" else c for c in sim_spec.cameras)
    spec = dataclasses.replace(sim_spec, cameras=cams)
    bag = make_bag("raw")  # recorded raw, spec says compressed: the topic is missing
    rep = _one(_convert([bag], spec, tmp_path / "ds.hdf5"))
    assert "missing required topic" in rep["error"] and "/cameras/front/image_raw/compressed" in rep["error"]
    with pytest.raises(ValueError, match="keep_modes needs mode_topic"):
        EpisodeRule(keep_modes=("TELEOP",)).validate()
