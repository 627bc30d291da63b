"""Demo bags written by the demo writer, read back with rosbags: topics, types, rates, stamps, QoS, content."""

from __future__ import annotations

import dataclasses
import json
from collections import defaultdict

import numpy as np
import pytest
from rosbags.rosbag2 import Reader

from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.sim.config import load_sim_config
from tp_wam_bridge.sim.demo_writer import run_episode, write_demos
from tp_wam_bridge.sim.lockstep import RunnerConfig
from tp_wam_bridge.sim.recorder import demo_topics
from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig


@pytest.fixture()
def small_spec(sim_spec_dict):
    """The sim cell spec with 80 x 60 images (same topics and rates), to keep test bags small."""
    for cam in sim_spec_dict["cameras"]:
        cam.update(width=80, height=60, intrinsics={k: v / 4 for k, v in cam["intrinsics"].items()})
        if cam.get("policy_roi"):
            cam["policy_roi"] = [v // 4 for v in cam["policy_roi"]]
    return CellSpec.from_dict(sim_spec_dict)


def _read(path, typestore):
    msgs = defaultdict(list)
    with Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            msgs[conn.topic].append((t_ns, typestore.deserialize_cdr(raw, conn.msgtype)))
    return types, qos, msgs


def test_demo_bag_has_the_architecture_topics_rates_and_stamps(tmp_path, small_spec, typestore):
    results = write_demos(tmp_path, episodes=1, style="ph", seed=0, spec=small_spec)
    assert [r.written for r in results] == [True]
    res = results[0]
    bag = tmp_path / "demo_0000"
    types, qos, msgs = _read(bag, typestore)
    expected = demo_topics(small_spec)
    assert types == {t: m for t, (m, _) in expected.items()}
    assert qos["/tp/arbitration"].durability.name == "TRANSIENT_LOCAL"
    for cam in small_spec.cameras:
        assert qos[cam.topic].reliability.name == "BEST_EFFORT"
    duration = res.sim_duration_s
    rates = {small_spec.follower.topic: 500.0, small_spec.leader.topic: 500.0, small_spec.hand.state.topic: 50.0,
             small_spec.hand.applied_topic: 50.0, "/cameras/front/image_raw": 30.0, "/cameras/wrist/image_raw": 30.0}
    for topic, rate in rates.items():
        n = len(msgs[topic])
        assert abs(n - duration * rate) <= 1.5, f"{topic}: {n} messages in {duration:.3f} s at {rate} Hz"
        stamps = np.array([cv.stamp_to_ns(m.header.stamp) for _, m in msgs[topic]])
        log_times = np.array([t for t, _ in msgs[topic]])
        np.testing.assert_array_equal(stamps, log_times)  # header stamps set, recorded with zero latency
        assert np.all(np.diff(stamps) > 0)
    assert len(msgs["/tp/arbitration"]) >= 10 * duration - 1

    # Content: joints by name, images decode at the spec size, the bridge in TELEOP, the hand closed and opened.
    follower = [cv.joint_state_to_arrays(m, small_spec.follower.joints) for _, m in msgs[small_spec.follower.topic]]
    leader = [cv.joint_state_to_arrays(m, small_spec.leader.joints) for _, m in msgs[small_spec.leader.topic]]
    q_f = np.array([s.position for s in follower])
    q_l = np.array([s.position for s in leader])
    assert follower[0].velocity is not None and follower[0].effort is not None
    assert np.abs(q_f[-1] - q_f[0]).max() > 0.3  # the arm did the task
    assert np.abs(q_f[:, :4] - q_l[:, :4]).max() < 0.1  # the follower followed the leader
    img = cv.image_to_rgb(msgs["/cameras/front/image_raw"][100][1])
    assert img.shape == (60, 80, 3) and img.std() > 5
    modes = [cv.msg_to_arbitration(m).mode for _, m in msgs["/tp/arbitration"]]
    assert modes[-1] == Mode.TELEOP and modes.count(Mode.TELEOP) > 0.9 * len(modes)
    grasp = np.array([cv.msg_to_hand_command(m).grasp_velocity_rad_s for _, m in msgs[small_spec.hand.applied_topic]])
    assert grasp.max() > 1.0 and grasp.min() < -1.0
    fingers = np.array([cv.joint_state_to_arrays(m, small_spec.hand.state.joints).position
                        for _, m in msgs[small_spec.hand.state.topic]])
    assert fingers[:, 1].max() > 0.9

    meta = json.loads((tmp_path / "demo_0000.json").read_text())
    assert meta["seed"] == 0 and meta["success"] and meta["phase"] == "hung" and meta["style"] == "ph"
    summary = json.loads((tmp_path / "demos.json").read_text())
    assert summary["written"] == 1 and summary["demos"][0]["bag"] == "demo_0000"
    assert load_sim_config(tmp_path / "sim_config.yaml").scene.mug_x_m == (0.62, 0.72)
    assert CellSpec.from_dict(__import__("yaml").safe_load((tmp_path / "cell_spec.yaml").read_text())) == small_spec
    with pytest.raises(FileExistsError, match="already holds demo bags"):
        write_demos(tmp_path, episodes=1, style="ph", seed=0, spec=small_spec)


def test_pipelined_and_in_process_recording_write_the_same_bag(tmp_path, small_spec, sim_config, typestore):
    short = RunnerConfig(max_duration_s=1.0, render_images=False)
    paths = {}
    for pipelined in (True, False):
        path = tmp_path / f"bag_{pipelined}"
        rc = short if pipelined else RunnerConfig(max_duration_s=1.0, render_images=True)
        res = run_episode(4, small_spec, sim_config, TeleoperatorConfig(), path, runner_config=rc, keep_failed=True,
                          pipelined=pipelined)
        assert res.written and not res.success and "task not done" in res.reason
        paths[pipelined] = path
    from tp_policy_node.data.task import bag_task

    assert bag_task(paths[True]) == bag_task(paths[False]) == sim_config.task  # metadata custom_data tp.task
    a, b = (_read(paths[k], typestore)[2] for k in (True, False))
    assert a.keys() == b.keys()
    for topic in a:
        assert [t for t, _ in a[topic]] == [t for t, _ in b[topic]], topic
    ia = cv.image_to_rgb(a["/cameras/wrist/image_raw"][-1][1])
    ib = cv.image_to_rgb(b["/cameras/wrist/image_raw"][-1][1])
    np.testing.assert_array_equal(ia, ib)


def test_failed_episode_leaves_no_bag(tmp_path, small_spec, sim_config):
    res = run_episode(4, small_spec, sim_config, TeleoperatorConfig(), tmp_path / "demo",
                      runner_config=RunnerConfig(max_duration_s=0.5, render_images=False))
    assert not res.written and "task not done" in res.reason
    assert list(tmp_path.iterdir()) == []


def test_compressed_camera_transport(tmp_path, sim_spec_dict, sim_config, typestore):
    """A cell spec with compressed cameras gets JPEG CompressedImage messages on .../compressed topics."""
    for cam in sim_spec_dict["cameras"]:
        cam.update(transport="compressed", topic=cam["topic"] + "/compressed")
    spec = CellSpec.from_dict(sim_spec_dict)
    place = dataclasses.replace(sim_config, task="place")
    res = run_episode(0, spec, place, TeleoperatorConfig(), tmp_path / "bag", keep_failed=True,
                      runner_config=RunnerConfig(max_duration_s=0.2, render_images=False))
    assert "tp.task: place" in (tmp_path / "bag" / "metadata.yaml").read_text() and res.task == "place"
    types, _, msgs = _read(tmp_path / "bag", typestore)
    assert res.written and types["/cameras/front/image_raw/compressed"] == "sensor_msgs/msg/CompressedImage"
    frames = msgs["/cameras/wrist/image_raw/compressed"]
    assert len(frames) == 6
    rgb = cv.compressed_to_rgb(frames[0][1])
    assert rgb.shape == (240, 320, 3) and rgb.std() > 5
