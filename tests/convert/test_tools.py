"""The command-line tools on real bags: inspect, convert (exit codes, summary), record (dry run), fast decoding."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tp_policy_node.data.bag_inspect import inspect_bag, recording_topics
from tp_policy_node.data.bag_reader import BagError, find_bags
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.joint_state_batch import JointStateBatchDecoder
from tp_policy_node.data.synthetic_bags import restamp
from tp_wam_bridge.msgs import convert as cv

ROOT = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000.0


def _tool(*args, check_rc=None):
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
    if check_rc is not None:
        assert proc.returncode == check_rc, proc.stdout + proc.stderr
    return proc


def test_inspect_reports_rates_gaps_and_spec_problems(make_bag, sim_spec):
    good = inspect_bag(make_bag("good"), sim_spec)
    assert good.ok, good.errors
    fol = good.topics["/follower/joint_states"]
    assert fol.count == 1500 and abs(fol.rate_hz - 500) < 1 and fol.gaps == 0
    assert good.topics["/cameras/front/image_raw"].to_dict()["mean_delay_s"] == pytest.approx(0.035, abs=1e-4)

    def faults(topic, i, t, msg):
        if topic == "/follower/joint_states" and 500 <= i < 560:
            return None  # 120 ms gap at 1.0 s
        if topic == "/bhand/joint_states" and i == 40:
            return restamp(msg, t - 0.3)
        return None if topic == "/cameras/wrist/image_raw" else msg

    bad = inspect_bag(make_bag("bad", edit=faults), sim_spec)
    text = "\n".join(bad.errors)
    warned = "\n".join(bad.warnings)
    assert not bad.ok
    assert "camera wrist (/cameras/wrist/image_raw): no messages" in text
    # What the converter repairs is a warning that says what conversion will do.
    assert "follower (/follower/joint_states): 1 gap(s) longer than 0.050 s (first at t=1700000000.998" in warned
    assert "conversion splits the demo there (episodes.on_gap: split" in warned
    assert "hand (/bhand/joint_states): 1 stamp(s) go backwards (first at t=1700000000.5" in warned
    assert "conversion drops these messages (backward_stamps: drop)" in warned


def test_inspect_and_convert_tools(make_bag, tmp_path, sim_spec):
    bags = tmp_path / "bags"
    make_bag("a", duration_s=2.0)
    make_bag("b", duration_s=2.0, seed=1)
    assert [p.name for p in find_bags([bags])] == ["a", "b"]
    (tmp_path / "nothing").mkdir()
    with pytest.raises(BagError, match="no bags inside"):
        find_bags([tmp_path / "nothing"])
    proc = _tool("tools/inspect_bag.py", str(bags), "--json", str(tmp_path / "ins.json"), check_rc=0)
    assert "satisfies the cell spec: yes" in proc.stdout
    assert len(json.loads((tmp_path / "ins.json").read_text())) == 2
    out = tmp_path / "ds.hdf5"
    proc = _tool("tools/convert_bags.py", str(bags), "--out", str(out), "--workers", "2", "--quiet", check_rc=0)
    assert "2 demos" in proc.stdout and "/follower/joint_states" in proc.stdout
    with DatasetFile(out) as ds:
        assert len(ds.demo_names) == 2
    summary = json.loads((tmp_path / "ds.summary.json").read_text())
    assert summary["totals"]["demos"] == 2 and summary["workers"] == 2
    cfg = tmp_path / "conv.yaml"
    cfg.write_text("episodes: {on_gap: drop, min_demo_s: 0.5}\nduplicate_stamps: fail\n")
    _tool("tools/convert_bags.py", str(bags / "a"), "--out", str(tmp_path / "c.hdf5"), "--config", str(cfg),
          "--quiet", check_rc=0)
    with DatasetFile(tmp_path / "c.hdf5") as ds:
        saved = json.loads(ds.attrs["converter_config"])
    assert saved["episodes"]["on_gap"] == "drop" and saved["duplicate_stamps"] == "fail"
    cfg.write_text("episodes: {on_gap: sometimes}\n")
    proc = _tool("tools/convert_bags.py", str(bags), "--out", str(tmp_path / "d.hdf5"), "--config", str(cfg),
                 check_rc=2)
    assert "episodes.on_gap" in proc.stderr and "sometimes" in proc.stderr
    empty = tmp_path / "empty_dir"
    (empty / "junk.mcap").parent.mkdir()
    (empty / "junk.mcap").write_bytes(b"not an mcap file")
    proc = _tool("tools/convert_bags.py", str(empty), "--out", str(tmp_path / "none.hdf5"), "--quiet", check_rc=1)
    assert "not written" in proc.stdout and "no readable message" in proc.stdout and "magic is invalid" in proc.stdout
    proc = _tool("tools/convert_bags.py", str(bags), "--out", str(tmp_path / "x.hdf5"), "--spec", "nope.yaml",
                 check_rc=2)
    assert "nope.yaml" in proc.stderr


def test_record_demo_dry_run_records_exactly_the_spec_topics(sim_spec):
    proc = subprocess.run(["bash", "tools/record_demo.sh", "--dry-run", "demo_7", "cell_sim"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60,
                          env={"PATH": "/usr/bin:/bin", "PYTHON": sys.executable})
    assert proc.returncode == 0, proc.stderr
    words = proc.stdout.split()
    assert words[:9] == ["ros2", "bag", "record", "-o", "demo_7", "-s", "mcap", "--storage-preset-profile",
                         "zstd_fast"]
    assert words[9] == "--topics" and words[10:] == recording_topics(sim_spec)
    assert {sim_spec.follower.topic, sim_spec.hand.applied_topic, "/cameras/wrist/image_raw"} <= set(words)


def test_fast_joint_state_decoding_equals_rosbags(typestore):
    f = cv.RosbagsFactory(typestore)
    want = [f"wam_j{i}" for i in range(1, 8)]
    rng = np.random.default_rng(3)
    datas, ref = [], []
    for i in range(120):
        names = want[::-1] if i % 5 == 1 else want + ["extra"] if i % 7 == 2 else list(want)
        vel = None if i % 3 == 0 else rng.normal(size=len(names))
        msg = cv.arrays_to_joint_state(f, T0 + i * 0.002, names, rng.normal(size=len(names)), vel, None,
                                       frame_id="x" * (i % 9))
        raw = typestore.serialize_cdr(msg, "sensor_msgs/msg/JointState")
        datas.append(raw)
        ref.append(cv.joint_state_to_arrays(typestore.deserialize_cdr(raw, "sensor_msgs/msg/JointState"), want))
    dec = JointStateBatchDecoder(want, typestore)
    for i, raw in enumerate(datas):  # one by one: every layout variant through both paths
        b = dec.decode([raw])
        assert b.stamps_s[0] == ref[i].stamp_s and np.array_equal(b.position[0], ref[i].position)
        assert (b.velocity is None) == (ref[i].velocity is None)
        if b.velocity is not None:
            assert np.array_equal(b.velocity[0], ref[i].velocity)
    same = [d for i, d in enumerate(datas) if i % 5 != 1 and i % 7 != 2 and i % 3 != 0 and i % 9 == 4]
    fast = JointStateBatchDecoder(want, typestore)
    batch = fast.decode(same * 3)
    assert fast.fast_rows == len(same) * 3 and fast.slow_rows == 0 and batch.position.shape == (len(same) * 3, 7)
    bad = cv.arrays_to_joint_state(f, T0, want[:6], np.zeros(6))
    with pytest.raises(cv.MessageError, match="lacks joints"):
        fast.decode([typestore.serialize_cdr(bad, "sensor_msgs/msg/JointState")])
