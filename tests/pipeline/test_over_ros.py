"""The ROS evaluation's ROS-free core (evaluation/over_ros.py): the launch it starts, what it makes of the messages,
and Ctrl-C to a real process group. The whole path over ROS runs in tests/ros/test_ros_evaluate.py."""

from __future__ import annotations

import math
import signal
import sys

import pytest

from tp_policy_node.evaluation.over_ros import LaunchedCell, LaunchSettings, RosEpisode, episode_wall_timeout_s
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs.convert import ArbitrationData, ChunkData, PolicyStatusData, TaskStatusData


def task(t, phase, index, done=False, success=False, reason=""):
    return TaskStatusData(t, "place", 7, phase, index, "on_table", success, done, success, reason, t - 100.0)


def arb(t, mode, reason, rejected=0):
    return ArbitrationData(t, mode, Mode.POLICY, reason, t, 0, True, 0.1, 0.0, 1.0, rejected)


def test_the_launch_is_the_users_with_the_scene_and_sim_time():
    s = LaunchSettings(spec="cell_sim_privileged", task="place", ckpt="runs/demo/train/temporal", cameras=False)
    cmd = s.command(100003, 15999)
    assert cmd[:4] == ["ros2", "launch", "tp_wam_bridge", "sim_cell.launch.py"]
    args = dict(a.split(":=", 1) for a in cmd[4:])
    assert args["seed"] == "100003" and args["use_sim_time"] == "true" and args["port"] == "15999"
    assert (args["replan"], args["backend"], args["cameras"], args["nfe"]) == ("execute", "auto", "false", "10")
    assert "replay_demo" not in args and "bridge_config" not in args
    replay = LaunchSettings(spec="cell_sim", task="lift", replay_demo="d.hdf5:demo_3").command(3, 1)
    assert "replay_demo:=d.hdf5:demo_3" in replay and not any(a.startswith("ckpt:=") for a in replay)


def test_an_episode_is_judged_by_the_cells_verdict_from_the_start_of_policy():
    ep = RosEpisode(index=0, seed=7, max_episode_s=20.0)
    ep.on_arbitration(arb(100.0, Mode.TELEOP, "TELEOP: leader linked"))
    ep.on_task(task(100.5, "none", 0))
    ep.on_chunk(ChunkData(100.4, ("a",), [[0.0]] * 16, 0.1, 2, 8, 0, 0.03))  # before POLICY: not counted
    ep.on_policy_status(PolicyStatusData(100.5, 5, False, 0, "execute", 0.5, 0.13, 0.03, "stale input hand: x"))
    assert ep.policy_alive and ep.over() is None and not ep.problems
    ep.on_arbitration(arb(101.0, Mode.HOLD, "POLICY requested: waiting"))
    ep.on_arbitration(arb(101.1, Mode.POLICY, "POLICY: fresh chunk"))
    for k in range(3):
        ep.on_chunk(ChunkData(101.0 + 0.7 * k, ("a",), [[0.0]] * 16, 0.1, 2, 8, k + 1, 0.04))
    ep.on_policy_status(PolicyStatusData(102.0, 20, False, 3, "execute", 0.3, 0.14, 0.04, "stale input hand: late"))
    ep.on_task(task(104.1, "grasped", 1))
    ep.on_task(task(109.6, "carried", 2))
    assert ep.over() is None and ep.elapsed_s() == pytest.approx(8.5)
    ep.on_task(task(113.1, "placed", 4, done=True, success=True, reason="mug placed on the coaster"))
    assert ep.over() == "mug placed on the coaster"
    r = ep.result(wall_s=30.0, cpu_s=40.0)
    assert r.success and r.phase == "placed" and r.end_reason == "mug placed on the coaster"
    assert r.duration_s == pytest.approx(12.0) and r.time_to_success_s == pytest.approx(12.0)
    assert r.reached_s["grasped"] == pytest.approx(3.0) and r.reached_s["over_coaster"] == pytest.approx(12.0)
    assert r.chunks == 3 and r.delivery_delay_ms == pytest.approx([40.0] * 3)
    changes = [m.split(":")[0] for m in r.mode_changes]  # times from POLICY's start
    assert changes == ["-1.10s -->TELEOP", "-0.10s TELEOP->HOLD", "0.00s HOLD->POLICY"]
    assert r.tick_problems == {"stale input hand": 1} and r.wall_s == 30.0 and r.cpu_s == 40.0


def test_the_time_limit_counts_simulated_time_after_policy_began_and_errors_fail():
    ep = RosEpisode(index=1, seed=8, max_episode_s=5.0)
    ep.on_task(task(50.0, "none", 0))
    assert ep.over() is None  # POLICY never began: no clock yet
    ep.on_arbitration(arb(50.0, Mode.POLICY, "POLICY: fresh chunk"))
    ep.on_task(task(54.9, "grasped", 1))
    assert ep.over() is None
    ep.on_task(task(55.0, "grasped", 1))
    assert ep.over() == "time limit (5.0 s)"
    r = ep.result(1.0, 1.0)
    assert not r.success and r.phase == "grasped" and r.end_reason == "time limit (5.0 s)"
    ep.error = "the launch ended during the episode"
    assert ep.result(1.0, 1.0).end_reason.startswith("error: the launch ended")
    assert math.isclose(episode_wall_timeout_s(25.0, 1.0), 280.0)


def test_ctrl_c_reaches_the_whole_process_group(tmp_path):
    """The launch and its children end on SIGINT to the group; one that ignores it is killed."""
    import time

    def wait_for_line(path, line, timeout_s=60.0):
        # Ctrl-C only once every process has its handlers: a signal during interpreter start-up can be lost
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if path.is_file() and line in path.read_text():
                return
            time.sleep(0.05)
        raise AssertionError(f"{path} never said {line!r}: {path.read_text() if path.is_file() else ''}")

    child = ("import signal, subprocess, sys, time; p = None; "
             "signal.signal(signal.SIGINT, lambda *a: (p.wait(), sys.exit(0))); "
             "p = subprocess.Popen([sys.executable, '-c', 'import time; print(\"child up\", flush=True); "
             "time.sleep(60)']); time.sleep(60)")
    cell = LaunchedCell([sys.executable, "-c", child], tmp_path / "launch.log", env=None)
    wait_for_line(tmp_path / "launch.log", "child up")
    code, cpu = cell.stop(timeout_s=20.0)
    assert code == 0 and cpu >= 0.0  # the grandchild got the SIGINT too, else the parent's wait would hang
    # started as under a CI runner or `nohup ... &`: SIGINT ignored, which processes without a handler of their own
    # (a recorder) would inherit and keep
    plain = ("import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', 'import time; "
             "print(\"child up\", flush=True); time.sleep(60)']); time.sleep(60)")
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        cell = LaunchedCell([sys.executable, "-c", plain], tmp_path / "plain.log", env=None)
    finally:
        signal.signal(signal.SIGINT, previous)
    wait_for_line(tmp_path / "plain.log", "child up")
    code, _ = cell.stop(timeout_s=20.0)
    assert code == -signal.SIGINT, code  # Ctrl-C ended it, not the SIGKILL after the timeout
    stubborn = LaunchedCell([sys.executable, "-c", "import signal, time; signal.signal(signal.SIGINT, "
                             "signal.SIG_IGN); print('ignoring', flush=True); time.sleep(60)"],
                            tmp_path / "stubborn.log", env=None)
    wait_for_line(tmp_path / "stubborn.log", "ignoring")
    code, _ = stubborn.stop(timeout_s=1.0)
    assert code == -signal.SIGKILL


def test_the_main_job_measures_the_headline_over_ros_where_ros_is_sourced(tmp_path, monkeypatch):
    """Where this interpreter has rclpy and `ros2` the job runs tools/ros_evaluate.py on the headline checkpoint
    after the lockstep evaluations, on every core; elsewhere it says why not, and the report says how to run it."""
    from tp_policy_node.pipeline import main_job
    from tp_policy_node.pipeline.config import MainJobConfig
    from tp_policy_node.pipeline.report import over_ros_lines

    cfg = MainJobConfig()
    monkeypatch.setattr(main_job, "ros_missing", lambda: "rclpy is not importable here (test)")
    job = main_job.MainJob(cfg, tmp_path / "a", echo=lambda _m: None)
    assert "eval_ros" not in job.graph.stages and "rclpy" in job.ros_skipped
    text = "\n".join(over_ros_lines(job, []))
    assert "not run in this job (rclpy is not importable here (test))" in text and "tools/ros_evaluate.py" in text

    monkeypatch.setattr(main_job, "ros_missing", lambda: None)
    job = main_job.MainJob(cfg, tmp_path / "b", echo=lambda _m: None)
    stage = job.graph.stages["eval_ros"]
    assert {"train_temporal", "eval_temporal_nfe10", "eval_demo_replay"} <= set(stage.upstream)
    jobs = {j.name: j for j in job.plan()}
    ros = jobs["eval_ros"]
    assert ros.argv[1].endswith("tools/ros_evaluate.py") and ros.cores == cfg.cores
    args = dict(zip(ros.argv[2::2], ros.argv[3::2]))
    assert args["--ckpt"].endswith("train/temporal") and args["--episodes"] == "20" and args["--nfe"] == "10"
    assert (args["--backend"], args["--replan"], args["--spec"]) == ("auto", "execute", "cell_sim_jpeg_held")
    assert args["--out"].endswith("eval/over_ros") and "--sim-config" in args and "--bridge-config" in args
    assert "eval_temporal_nfe10" in ros.deps
    off = main_job.MainJob(MainJobConfig(ros_episodes=0), tmp_path / "c", echo=lambda _m: None)
    assert "eval_ros" not in off.graph.stages and off.ros_skipped == "ros_episodes: 0"
