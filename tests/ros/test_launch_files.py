"""The launch files load with the installed launch / launch_ros and describe the nodes they should."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("rclpy", reason="rclpy is not installed: these tests need a sourced ROS 2 Jazzy")
launch = pytest.importorskip("launch", reason="the ROS 2 launch package is not installed")
launch_ros = pytest.importorskip("launch_ros", reason="launch_ros is not installed")

ROOT = Path(__file__).resolve().parents[2]
FILES = sorted((ROOT / "ros2_ws" / "src").glob("*/launch/*.launch.py"))


def load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem.replace(".", "_"), path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description()


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_launch_description_builds(path):
    desc = load(path)
    assert isinstance(desc, launch.LaunchDescription)
    args = {a.name for a in desc.get_launch_arguments()}
    assert args, f"{path.name} declares no arguments"


def test_sim_cell_launch_starts_sim_bridge_and_optional_policy():
    desc = load(next(p for p in FILES if p.name == "sim_cell.launch.py"))
    nodes = [e for e in desc.entities if isinstance(e, launch_ros.actions.Node)]
    lifecycle = [n for n in nodes if isinstance(n, launch_ros.actions.LifecycleNode)]
    assert len(nodes) == 3 and len(lifecycle) == 1  # sim_cell, bridge; the policy (lifecycle)
    assert lifecycle[0].condition is not None  # only with ckpt:=...


def test_replay_launch_requires_a_bag():
    desc = load(next(p for p in FILES if p.name == "replay.launch.py"))
    bag = next(a for a in desc.get_launch_arguments() if a.name == "bag")
    assert bag.default_value is None  # required
