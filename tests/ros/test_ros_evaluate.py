"""Success measured over the real ROS 2 graph (tools/ros_evaluate.py): sim_cell + bridge + the policy node, launched
as a user launches them, judged by the cell's task topic."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="rclpy is not installed: these tests need a sourced ROS 2 Jazzy")

ROOT = Path(__file__).resolve().parents[2]


def _tool(*args, timeout_s=600):
    return subprocess.run([sys.executable, str(ROOT / "tools" / args[0]), *map(str, args[1:])], capture_output=True,
                          text=True, timeout=timeout_s, stdin=subprocess.DEVNULL, cwd=ROOT)


def test_a_demo_replayed_through_the_policy_node_over_ros_does_the_task(tmp_path):
    """A recorded `lift` demo (tools/sim_demos.py, converted like a user's bag) played as chunks through the policy
    node (`replay_demo:=`) on its own scene over ROS: the node's receding horizon, the bridge on sim time, the
    cell's judge on /sim/task_status says the mug was held up; Ctrl-C leaves no process behind."""
    demos, data, out = tmp_path / "demos", tmp_path / "lift.hdf5", tmp_path / "eval_ros"
    made = _tool("sim_demos.py", "--episodes", 1, "--task", "lift", "--out", demos, "--seed", 5,
                 "--spec", "cell_sim_privileged", "--no-cameras")
    assert made.returncode == 0, made.stdout[-2000:] + made.stderr[-2000:]
    conv = _tool("convert_bags.py", demos, "--spec", "cell_sim_privileged", "--out", data)
    assert conv.returncode == 0, conv.stdout[-2000:] + conv.stderr[-2000:]
    run = _tool("ros_evaluate.py", "--replay-demos", data, "--episodes", 1, "--out", out, "--max-episode-s", 20)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    report = json.loads((out / "eval.json").read_text())
    ep = report["episodes"][0]
    log = (out / "logs" / "episode_000.log").read_text(errors="replace")
    assert ep["success"] and ep["end_reason"] == "mug held up", (ep, log[-3000:])
    assert ep["seed"] == 5 and report["task"] == "lift" and report["checkpoint"]["method"] == "demo_replay"
    assert ep["mode_changes"][-1].split(":")[0].endswith("HOLD->POLICY"), ep["mode_changes"]
    # receding horizon through the node: a chunk every few ticks, not one per tick
    assert 0 < ep["chunks"] <= ep["duration_s"] * 10 / 4, (ep["chunks"], ep["duration_s"])
    assert report["over_ros"]["launch"][:4] == ["ros2", "launch", "tp_wam_bridge", "sim_cell.launch.py"]
    assert "Cannot shutdown a ROS adapter" not in log and "Traceback" not in log, log[-3000:]
    assert not ep["events"], ep["events"]  # the launch ended cleanly on Ctrl-C
    # a bridge YAML from before the receding horizon (stale after 0.5 s, less than the 8 rows' 0.8 s) would hold
    # every chunk before its rows ran out and be measured as a failing policy: refused before any launch
    old = tmp_path / "old_bridge.yaml"
    old.write_text("executor: {chunk_timeout_s: 0.5}\n")
    refused = _tool("ros_evaluate.py", "--replay-demos", data, "--episodes", 1, "--out", tmp_path / "refused",
                    "--bridge-config", old)
    assert refused.returncode == 2 and "executor.chunk_timeout_s" in refused.stderr, refused.stderr[-2000:]
    assert not (tmp_path / "refused" / "logs").exists()
