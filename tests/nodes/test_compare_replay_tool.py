"""tools/compare_replay.py on a real replay bag written here (live and /recorded follower streams)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np

from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.bags import BagWriter

TOOL = Path(__file__).resolve().parents[2] / "tools" / "compare_replay.py"


def load_tool():
    spec = importlib.util.spec_from_file_location("compare_replay", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_replay_bag(path, spec, typestore, offset_rad=0.0):
    f = cv.RosbagsFactory(typestore)
    names = spec.follower.joints
    with BagWriter(path, typestore=typestore) as bag:
        for topic in ("/follower/joint_states", "/recorded/follower/joint_states"):
            bag.add_topic(topic, "sensor_msgs/msg/JointState")
        for i in range(1500):  # 3 s at 500 Hz
            t = 100.0 + i * 0.002
            q = 0.3 * np.sin(np.arange(1, 8) * 0.5 * t)
            bag.write("/recorded/follower/joint_states", int(t * 1e9),
                      cv.arrays_to_joint_state(f, t, names, q))
            live = q + offset_rad * (np.arange(7) == 3)
            bag.write("/follower/joint_states", int(t * 1e9) + 1000,
                      cv.arrays_to_joint_state(f, t + 0.0001, names, live))
    return path


def test_compare_tool_reports_and_gates(tmp_path, sim_spec, typestore, capsys):
    tool = load_tool()
    bag = write_replay_bag(tmp_path / "replay", sim_spec, typestore, offset_rad=0.05)
    out = tmp_path / "report.json"
    assert tool.main([str(bag), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "wam_j4" in text and "/follower/joint_states" in text
    report = json.loads(out.read_text())
    j4 = next(j for j in report["joints"] if j["name"] == "wam_j4")
    assert abs(j4["mean_rad"] - 0.05) < 1e-3 and report["samples"] > 1400
    others = [j["rms_rad"] for j in report["joints"] if j["name"] != "wam_j4"]
    assert max(others) < 1e-3
    assert tool.main([str(bag), "--max-rms", "0.001"]) == 1
    assert "FAIL: total rms" in capsys.readouterr().err


def test_compare_tool_names_a_missing_topic(tmp_path, sim_spec, typestore, capsys):
    tool = load_tool()
    bag = write_replay_bag(tmp_path / "replay", sim_spec, typestore)
    assert tool.main([str(bag), "--reference-topic", "/nope"]) == 2
    assert "no topic /nope" in capsys.readouterr().err
