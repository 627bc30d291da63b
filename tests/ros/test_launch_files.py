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


def _port_free(port: int) -> bool:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _run_tool(*args, timeout_s=300):
    import subprocess
    import sys

    return subprocess.run([sys.executable, str(ROOT / "tools" / args[0]), *map(str, args[1:])], capture_output=True,
                          text=True, timeout=timeout_s, stdin=subprocess.DEVNULL, cwd=ROOT)


def test_a_demo_recorded_through_ros2_launch_converts_and_replays(tmp_path, ros_process, waiter, ros2_cli):
    """`ros2 launch tp_wam_bridge sim_cell.launch.py operator:=ph record:=DIR` (the README's step 2, on sim time)
    records the demo topics with `ros2 bag record`; Ctrl-C ends every process; tools/convert_bags.py converts
    the bag and tools/replay.py replays it against the simulated WAM within compare_replay's bound."""
    import json
    import os

    import h5py

    port = 15900 + os.getpid() % 100
    bag = tmp_path / "demo_ros"
    launch_proc = ros_process(["ros2", "launch", "tp_wam_bridge", "sim_cell.launch.py", "operator:=ph", "seed:=3",
                               f"record:={bag}", f"port:={port}", "use_sim_time:=true", "real_time_factor:=0.5"],
                              "launch")
    recorder_log = "Recording..."
    assert waiter(lambda: recorder_log in launch_proc.output() and "500 Hz loop running" in launch_proc.output(),
                  120.0), launch_proc.output()[-4000:]
    # 6 s of simulated time from the recorder's start (the leader's own stamps on sim time)

    def sim_now():
        out = ros2_cli("topic", "echo", "--no-daemon", "--once", "--field", "clock.sec", "/clock", timeout_s=60)
        return int(out.stdout.split()[0]) if out.returncode == 0 and out.stdout.strip() else None

    t0 = sim_now()
    assert t0 is not None
    assert waiter(lambda: (sim_now() or 0) >= t0 + 6, 180.0, period_s=1.0)
    assert launch_proc.stop(60.0) == 0, launch_proc.output()[-4000:]
    assert not launch_proc.group_alive(), "processes left behind by the launch"
    assert _port_free(port)
    out = launch_proc.output()
    assert "Traceback" not in out and "context is invalid" not in out, out[-4000:]
    assert (bag / "metadata.yaml").exists(), out[-3000:]

    data = tmp_path / "demo.hdf5"
    conv = _run_tool("convert_bags.py", bag, "--spec", "cell_sim", "--out", data, "--min-demo-s", "1.0")
    assert conv.returncode == 0, conv.stdout[-3000:] + conv.stderr[-3000:]
    with h5py.File(data, "r") as f:
        assert len(f["data"]) >= 1, list(f["data"])
        demo = f["data"][sorted(f["data"])[0]]
        assert demo["actions"].shape[0] >= 10 and len(demo["timestamps"]) == demo["actions"].shape[0]
    rep = _run_tool("replay.py", bag, "--spec", "cell_sim", "--json", tmp_path / "replay.json")
    assert rep.returncode == 0, rep.stdout[-3000:] + rep.stderr[-3000:]
    # The bridge waits for the first /clock: no joint state stamped 0 s before it, nothing left out.
    assert "left out" not in rep.stdout, rep.stdout[:2000]
    report = json.loads((tmp_path / "replay.json").read_text())
    rms = report["tracking"]["total_rms_rad"]
    print(f"tools/replay.py on the ROS-recorded demo: tracking rms {rms:.2e} rad")
    assert rms <= 0.02, report["tracking"]


@pytest.mark.parametrize("bad", ["spec:=/nonexistent/cell.yaml", "record:=EXISTING"])
def test_a_failed_launch_leaves_no_process_behind(bad, tmp_path, ros_process):
    """A node or the recorder failing at start ends the whole launch (Shutdown on exit): no orphan keeps the
    simulated arms' UDP port, so the next launch starts."""
    import os

    port = 15800 + os.getpid() % 100
    arg = bad.replace("EXISTING", str(tmp_path))
    launch_proc = ros_process(["ros2", "launch", "tp_wam_bridge", "sim_cell.launch.py", arg, f"port:={port}",
                               "cameras:=false"], "launch")
    try:
        code = launch_proc.proc.wait(120)
    except Exception:
        raise AssertionError("the launch kept running after a failure:\n" + launch_proc.output()[-4000:]) from None
    import time

    deadline = time.monotonic() + 20
    while launch_proc.group_alive() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not launch_proc.group_alive(), launch_proc.output()[-3000:]
    assert _port_free(port)
    out = launch_proc.output()
    assert "process has died" in out and "shutting down launched system" in out, out[-3000:]
    assert code is not None


def test_the_launch_spec_is_spec_arg_else_the_checkpoints_else_cell_sim(tmp_path, tiny_checkpoint):
    """LaunchCellSpec (cell_launch_actions.py), as `ros2 launch` performs it: `spec:=` wins; without it a checkpoint
    runs on its own spec (the installed `checkpoint_spec` executable); without either, cell_sim."""
    import sys

    from launch import LaunchContext

    from tp_wam_bridge.cell_spec import load_cell_spec

    sys.path.insert(0, str(ROOT / "ros2_ws" / "src" / "tp_wam_bridge" / "launch"))
    from cell_launch_actions import LaunchCellSpec

    ckpt = tiny_checkpoint(tmp_path / "held", load_cell_spec("cell_sim_jpeg_held"), trunk="conv")

    def perform(**args):
        context = LaunchContext()
        context.launch_configurations.update({"spec": "", "ckpt": "", **args})
        return LaunchCellSpec().perform(context)

    assert perform() == "cell_sim"
    assert perform(spec="cell_sim_privileged", ckpt=str(ckpt)) == "cell_sim_privileged"
    assert perform(ckpt=str(ckpt)) == "cell_sim_jpeg_held"
    with pytest.raises(RuntimeError, match="does not exist"):
        perform(ckpt=str(tmp_path / "nowhere"))


def test_a_camera_checkpoint_launches_on_its_own_spec_without_a_spec_argument(tmp_path, ros_process, waiter,
                                                                             ros2_cli, tiny_checkpoint):
    """`ros2 launch tp_wam_bridge sim_cell.launch.py ckpt:=<a checkpoint of cell_sim_jpeg_held>` (what the main job
    trains), no spec:=: the simulator renders the JPEG topics the checkpoint was trained on, the policy node
    configures on its spec (cell_sim, the old default, refuses its held hand command), goes active and publishes
    chunks from the rendered cameras."""
    import os

    from tp_wam_bridge.cell_spec import load_cell_spec

    ckpt = tiny_checkpoint(tmp_path / "held", load_cell_spec("cell_sim_jpeg_held"), trunk="conv")
    port = 15700 + os.getpid() % 100
    launch_proc = ros_process(["ros2", "launch", "tp_wam_bridge", "sim_cell.launch.py", f"ckpt:={ckpt}",
                               f"port:={port}", "use_sim_time:=true", "real_time_factor:=0.5"], "launch")
    assert waiter(lambda: "active: ticking" in launch_proc.output(), 240.0, period_s=0.5), \
        launch_proc.output()[-4000:]
    topics = ros2_cli("topic", "list", "--no-daemon", timeout_s=60).stdout.split()
    assert {"/cameras/front/image_raw/compressed", "/cameras/wrist/image_raw/compressed"} <= set(topics), topics
    assert "/cameras/front/image_raw" not in topics
    chunk = ros2_cli("topic", "echo", "--no-daemon", "--once", "/tp/action_chunk", timeout_s=120)
    assert chunk.returncode == 0 and chunk.stdout.strip(), chunk.stderr[-2000:] + launch_proc.output()[-3000:]
    assert launch_proc.stop(60.0) == 0, launch_proc.output()[-4000:]
    out = launch_proc.output()
    assert "Traceback" not in out and "refused" not in out, out[-4000:]
