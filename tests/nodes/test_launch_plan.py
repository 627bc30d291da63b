"""What the launch files run: the replay's topic moves, bag play/record commands; launch files are well-formed."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tp_wam_bridge.serve.launch_plan import (
    bag_play_command,
    bag_record_command,
    recorded,
    replay_record_topics,
    replay_remaps,
)

ROOT = Path(__file__).resolve().parents[2]
LAUNCH_FILES = sorted((ROOT / "ros2_ws" / "src").glob("*/launch/*.launch.py"))


def test_replay_moves_what_the_live_graph_publishes(sim_spec):
    remaps = replay_remaps(sim_spec)
    assert remaps["/leader/joint_states"] == "/recorded/leader/joint_states"
    assert remaps["/follower/joint_states"] == "/recorded/follower/joint_states"
    assert remaps["/bhand/joint_states"] == "/recorded/bhand/joint_states"
    assert remaps["/tp/arbitration"] == "/recorded/tp/arbitration"
    assert remaps["/bhand/command_applied"] == "/bhand/command"  # replayed as the operator's command
    # cameras are replayed unchanged: they feed the policy
    assert not any(t.startswith("/cameras") for t in remaps)
    assert recorded("tp/x") == "/recorded/tp/x"


def test_bag_play_command(sim_spec):
    cmd = bag_play_command("demos/d0", sim_spec, rate=0.5)
    assert cmd[:4] == ["ros2", "bag", "play", "demos/d0"]
    assert cmd[cmd.index("--rate") + 1] == "0.5" and cmd[cmd.index("--clock") + 1] == "500"
    remap = cmd[cmd.index("--remap") + 1 :]
    assert "/leader/joint_states:=/recorded/leader/joint_states" in remap and len(remap) == 7
    with pytest.raises(ValueError, match="rate must be > 0"):
        bag_play_command("x", sim_spec, rate=0.0)


def test_record_commands(sim_spec):
    rec = bag_record_command("out/r0", replay_record_topics(sim_spec), use_sim_time=True)
    assert rec[:7] == ["ros2", "bag", "record", "-o", "out/r0", "-s", "mcap"] and "--use-sim-time" in rec
    topics = rec[rec.index("--topics") + 1 :]
    assert "/recorded/follower/joint_states" in topics and "/follower/joint_states" in topics
    assert "--use-sim-time" not in bag_record_command("x", ["/a"], use_sim_time=False)


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: f"{p.parent.parent.name}/{p.name}")
def test_launch_files_define_generate_launch_description(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in names
    # every node they start is an entry point of the package that owns it
    for call in ast.walk(tree):
        if isinstance(call, ast.Call) and getattr(call.func, "id", "") in ("Node", "LifecycleNode"):
            kw = {k.arg: k.value for k in call.keywords}
            pkg, exe = kw["package"].value, kw["executable"].value
            setup = (ROOT / "ros2_ws" / "src" / pkg / "setup.py").read_text()
            assert f'"{exe} = {pkg}.nodes.' in setup, f"{path.name}: {pkg} has no entry point {exe}"


def test_there_are_launch_files_for_real_sim_and_replay():
    names = {p.name for p in LAUNCH_FILES}
    assert {"real_cell.launch.py", "sim_cell.launch.py", "replay.launch.py", "policy.launch.py"} <= names


STDLIB_OK = {"launch", "launch_ros", "lifecycle_msgs"}


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: f"{p.parent.parent.name}/{p.name}")
def test_launch_files_import_only_launch_launch_ros_and_the_standard_library(path):
    """`ros2 launch` runs them under ROS's interpreter, which need not see the venv (no rosbags, no torch); a module
    beside them (their shared launch actions) may be imported if it keeps to the same rule, and is installed."""
    import sys

    def imports(file):
        tree = ast.parse(file.read_text(), filename=str(file))
        found = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                found.add((node.module or "").split(".")[0])
        return found

    imported = imports(path)
    siblings = {m for m in imported if (path.parent / f"{m}.py").is_file()}
    for m in siblings:
        imported |= imports(path.parent / f"{m}.py")
    foreign = {m for m in imported - siblings if m not in STDLIB_OK and m not in sys.stdlib_module_names}
    assert not foreign, f"{path.name} imports {sorted(foreign)}"
    setup = (path.parents[1] / "setup.py").read_text()
    assert not siblings or 'glob("launch/*.py")' in setup, "a module beside the launch files must be installed"


def test_demo_topics_are_the_converters_list(sim_spec):
    from tp_policy_node.data.bag_inspect import recording_topics
    from tp_wam_bridge.cell_spec import load_cell_spec
    from tp_wam_bridge.serve.launch_plan import demo_topics

    for spec in (sim_spec, load_cell_spec("cell_real")):
        assert sorted(demo_topics(spec)) == sorted(recording_topics(spec))


def test_bag_process_builds_the_ros2_bag_commands(tmp_path):
    from tp_wam_bridge.config_io import ConfigError
    from tp_wam_bridge.serve.bag_process import command

    rec = command(["record-demo", "--spec", "cell_sim", "--out", str(tmp_path / "d0"), "--use-sim-time", "true"])
    assert rec[:3] == ["ros2", "bag", "record"] and "--use-sim-time" in rec and "/cameras/front/image_raw" in rec
    assert "--use-sim-time" not in command(["record-demo", "--out", str(tmp_path / "d1"), "--use-sim-time", "false"])
    assert "/recorded/follower/joint_states" in command(["record-replay", "--out", str(tmp_path / "r0")])
    with pytest.raises(ConfigError, match="exists already"):
        command(["record-demo", "--out", str(tmp_path)])
    with pytest.raises(ConfigError, match="not a rosbag2 folder"):
        command(["play-replay", "--bag", str(tmp_path / "nothing")])
    with pytest.raises(ValueError, match="rate must be > 0"):
        command(["play-replay", "--bag", str(tmp_path), "--rate", "0"])
