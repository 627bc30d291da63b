"""The policy lifecycle node on ROS: chunks from a checkpoint given recorded inputs; lifecycle; parameters."""

from __future__ import annotations

import threading

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="rclpy is not installed: these tests need a sourced ROS 2 Jazzy")

T0 = 1_700_000_000.0


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from tp_policy_node.data.synthetic_bags import SyntheticBagOptions, write_synthetic_bag
    from tp_wam_bridge.cell_spec import load_cell_spec

    spec = load_cell_spec("cell_sim")
    root = tmp_path_factory.mktemp("policy_node")
    bag = write_synthetic_bag(root / "demo", spec, SyntheticBagOptions(duration_s=3.0, image_size=(64, 48), t0_s=T0))
    return spec, bag, root


@pytest.fixture(scope="module")
def ckpt(recorded, tiny_checkpoint):
    spec, _, root = recorded
    return tiny_checkpoint(root / "ckpt", spec)


def make_policy_node(ctx, ckpt_path, **extra):
    from rclpy.parameter import Parameter

    from tp_policy_node.nodes.policy_node import PolicyNode

    overrides = [Parameter("ckpt", value=str(ckpt_path)), Parameter("autostart", value=False),
                 Parameter("nfe", value=2), Parameter("use_sim_time", value=True)]
    overrides += [Parameter(k, value=v) for k, v in extra.items()]
    return PolicyNode(context=ctx, parameter_overrides=overrides)


def _chunk_probe(name, bag, ros_context, spinner, bag_player):
    """A node that collects /tp/action_chunk (as ChunkData, under a lock) and plays `bag` to the policy."""
    from tp_msgs.msg import ActionChunk

    from tp_wam_bridge.msgs.convert import msg_to_chunk
    from tp_wam_bridge.nodes.ros_qos import reliable, sensor_data

    probe = spinner.add(rclpy.create_node(name, context=ros_context))
    chunks, lock = [], threading.Lock()

    def on_chunk(msg):
        with lock:
            chunks.append(msg_to_chunk(msg))

    probe.create_subscription(ActionChunk, "/tp/action_chunk", on_chunk, reliable(10))
    player = bag_player(probe, bag, lambda t: sensor_data() if t.startswith("/cameras") else reliable(100))
    return probe, chunks, lock, player


def test_policy_publishes_chunks_from_recorded_inputs(recorded, ckpt, ros_context, spinner, waiter, bag_player):
    """On sim time, fed the recorded messages without loss, with `replan:=tick`: a chunk per 0.1 s tick, each equal
    to the policy run offline on the same bag at the same tick (exactly: same messages, same observation, same
    network). (The default schedule, a chunk as the executed rows run out: the lifecycle test below.)"""
    from rclpy.lifecycle import TransitionCallbackReturn

    from tp_policy_node.data.bag_reader import BagSource
    from tp_policy_node.data.resampler import Resampler
    from tp_policy_node.policy.policy import Policy
    from tp_policy_node.serve.inputs import PolicyInputs, input_routes
    from tp_policy_node.serve.params import topic_defaults
    from tp_wam_bridge.msgs.typestore import jazzy_typestore

    spec, bag, _ = recorded
    probe, chunks, lock, player = _chunk_probe("probe", bag, ros_context, spinner, bag_player)
    node = spinner.add(make_policy_node(ros_context, ckpt, replan="tick"))
    ticks_run, tick = [0], node._tick

    seen = {}

    def counted_tick():
        tick()
        ticks_run[0] += 1
        t = node.ticker.last_observation_s
        if t is not None and t not in seen:
            with node.inputs.lock:
                seen[t] = node.inputs.resampler.observation(t)

    node._tick = counted_tick  # what the poll timer calls on a complete observation: the test waits for it
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    routes = input_routes(topic_defaults(spec))
    # every input and /clock matched before the first message: a message sent before discovery is lost
    for topic in [*routes, "/clock"]:
        assert waiter(lambda topic=topic: probe.count_subscribers(topic) > 0, 10.0), topic
    assert waiter(lambda: probe.count_publishers("/tp/action_chunk") > 0 and node.count_subscribers(
        "/tp/action_chunk") > 0, 10.0)

    def delivered():
        return sum(node.inputs.received.values())

    def settle(prev_s, clock_s):  # wait for the tick of the newest complete observation (the node's TickTrigger)
        def ticked():
            with node.inputs.lock:
                ready = node.inputs.resampler.ready_time_s()
            return ready is None or node._trigger.last_ready_s == ready
        assert waiter(ticked, 10.0), (ticks_run, node._trigger.last_ready_s)

    sent = player.play_lockstep(delivered, set(routes), stop_s=T0 + 2.0, settle=settle)
    assert waiter(lambda: bool(chunks) and chunks[-1].stamp_s >= T0 + 1.8, 10.0)
    with lock:
        live = list(chunks)
    assert sum(node.inputs.refused.values()) == 0 and delivered() == sent
    # 10 Hz on sim time: one chunk per 0.1 s tick once every input is in (the first tick needs all of them)
    ticks = [round((c.stamp_s - T0) * 10) for c in live]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks))), ticks
    assert ticks[0] <= 2 and len(live) >= 17, ticks
    for c in live:
        assert c.positions.shape == (16, 9) and c.joint_names == spec.state_names
        assert (c.first_future_index, c.execute_steps) == (2, 8)
        assert abs(c.stamp_s * 10 - round(c.stamp_s * 10)) < 1e-6 and T0 <= c.stamp_s < T0 + 2.0
        assert 0.0 <= c.inference_latency_s < 1.0
    assert [c.sequence for c in live] == sorted(c.sequence for c in live)
    # each chunk equals the policy run offline on the same recorded messages at the same tick
    offline = PolicyInputs(Resampler(spec))
    store = jazzy_typestore()
    with BagSource(bag) as src:
        for raw in src.messages():
            offline.on_message(raw.topic, store.deserialize_cdr(bytes(raw.data), raw.msgtype), None, routes)
    policy = Policy.from_checkpoint(ckpt)
    assert set(seen) >= {c.stamp_s for c in live}
    for c in live[:: max(1, len(live) // 5)]:
        obs = offline.resampler.observation(c.stamp_s)
        # the observation the node used at that tick is the converter's, bit for bit ...
        for got, want in ((seen[c.stamp_s].state_history, obs.state_history), (seen[c.stamp_s].low_dim, obs.low_dim)):
            np.testing.assert_array_equal(got, want)
        for name, frames in obs.images.items():
            np.testing.assert_array_equal(seen[c.stamp_s].images[name], frames)
        # ... and the chunk is the same float32 network on it: equal up to float32 rounding (the same input
        # run in another thread may take other kernel paths; measured <= 2.3e-7 rad, bound 2e-6 rad)
        expected = policy.act(obs, nfe=2, sampler="ode").positions
        np.testing.assert_allclose(c.positions, expected, rtol=0, atol=2e-6)

    # deactivate: no chunk while inactive, although the inputs (and the clock) keep coming
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    with lock:
        n_before = len(chunks)
    player.play_lockstep(delivered, set(routes), start_s=T0 + 2.0, stop_s=T0 + 2.6)
    with lock:
        assert len(chunks) == n_before
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    player.play_lockstep(delivered, set(routes), start_s=T0 + 2.6)
    assert waiter(lambda: len(chunks) > n_before, 5.0)


@pytest.fixture(scope="module")
def recorded_jpeg(tmp_path_factory, tiny_checkpoint):
    """The cameras-only main job's cell (cell_sim with both cameras as JPEG on `.../compressed`, the tool pose from
    the follower's joints in the conditioning, the hand command held: place_cam_held.yaml's) and a checkpoint
    with the cpu preset's keypoint encoder on its policy images (front region 108x72, wrist 64x48). The bag's
    applied hand command is two button presses with zeros between (close 0.6-0.9 s, open 1.5-1.7 s), so the
    held state differs from the applied one on most ticks."""
    from tp_policy_node.data.synthetic_bags import SyntheticBagOptions, replace_fields, write_synthetic_bag
    from tp_wam_bridge.cell_spec import load_cell_spec

    spec = load_cell_spec("cell_sim_jpeg_held")
    assert {c.transport for c in spec.cameras} == {"compressed"}
    assert [f.field for f in spec.state if f.source == "hand_command_applied"] == ["held"]
    root = tmp_path_factory.mktemp("policy_node_jpeg")

    def presses(topic, i, stamp, msg):
        if topic != spec.hand.applied_topic:
            return msg
        tau = stamp - T0
        grasp = 1.2 if 0.6 <= tau < 0.9 else -1.5 if 1.5 <= tau < 1.7 else 0.0
        return replace_fields(msg, spread_velocity_rad_s=0.0, grasp_velocity_rad_s=grasp)

    bag = write_synthetic_bag(root / "demo", spec, SyntheticBagOptions(duration_s=2.5, t0_s=T0), presses)
    return spec, bag, tiny_checkpoint(root / "ckpt", spec, trunk="conv"), root


def test_camera_checkpoint_on_compressed_topics_sees_what_the_converter_wrote(recorded_jpeg, ros_context, spinner,
                                                                             waiter, bag_player):
    """A keypoint-encoder checkpoint of the JPEG cell over ROS: the node decodes the recorded CompressedImage
    topics (native 320x240, cut to the front camera's region, resized) and publishes a chunk per tick; its
    observation at each tick is, bit for bit, the training window the converter wrote for that tick
    (tools/convert_bags.py's library on the same bag: state history, hand joints, both cameras' frames), and the
    chunk is the network on it."""
    from rclpy.lifecycle import TransitionCallbackReturn

    from tp_policy_node.data.converter import convert_bags
    from tp_policy_node.data.dataset_file import DatasetFile
    from tp_policy_node.data.windows import observation_at
    from tp_policy_node.policy.policy import Policy
    from tp_policy_node.serve.inputs import input_routes
    from tp_policy_node.serve.params import topic_defaults

    spec, bag, ckpt, root = recorded_jpeg
    out = root / "converted.hdf5"
    summary = convert_bags([bag], spec, out, progress=False)
    assert summary["totals"]["demos"] == 1, summary["bags"][0]
    with DatasetFile(out) as ds:
        demo = ds.load_demo(ds.demo_names[0])
    row_of = {round(float(t), 6): i for i, t in enumerate(demo.timestamps_s)}

    probe, chunks, lock, player = _chunk_probe("probe_jpeg", bag, ros_context, spinner, bag_player)
    node = spinner.add(make_policy_node(ros_context, ckpt, replan="tick"))  # the checkpoint's own spec
    seen, tick = {}, node._tick

    def recording_tick():
        tick()
        t = node.ticker.last_observation_s
        if t is not None and t not in seen:
            with node.inputs.lock:
                seen[t] = node.inputs.resampler.observation(t)

    node._tick = recording_tick
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    routes = input_routes(topic_defaults(spec))
    assert {c.topic for c in spec.cameras} <= set(routes), routes
    for topic in [*routes, "/clock"]:
        assert waiter(lambda topic=topic: probe.count_subscribers(topic) > 0, 10.0), topic

    def delivered():
        return sum(node.inputs.received.values())

    def settle(prev_s, clock_s):
        def ticked():
            with node.inputs.lock:
                ready = node.inputs.resampler.ready_time_s()
            return ready is None or node._trigger.last_ready_s == ready
        assert waiter(ticked, 10.0)

    sent = player.play_lockstep(delivered, set(routes), stop_s=T0 + 2.0, settle=settle)
    assert waiter(lambda: bool(chunks) and chunks[-1].stamp_s >= T0 + 1.8, 10.0)
    with lock:
        live = list(chunks)
    assert sum(node.inputs.refused.values()) == 0 and delivered() == sent
    assert len(live) >= 15 and all(c.positions.shape == (16, 9) for c in live)
    policy = Policy.from_checkpoint(ckpt)
    compared = 0
    for c in live:
        i = row_of.get(round(c.stamp_s, 6))
        if i is None:
            continue  # a tick the converter has no row for (before its first complete window)
        got, want = seen[c.stamp_s], observation_at(demo, i, spec)
        np.testing.assert_array_equal(got.state_history.astype(np.float32), want.state_history.astype(np.float32))
        np.testing.assert_array_equal(got.low_dim.astype(np.float32), want.low_dim.astype(np.float32))
        for cam in spec.conditioning.cameras:
            assert got.images[cam].shape[1:3] == (spec.camera(cam).policy_height, spec.camera(cam).policy_width)
            np.testing.assert_array_equal(got.images[cam], want.images[cam])
        if compared % 5 == 0:
            np.testing.assert_allclose(c.positions, policy.act(got, nfe=2, sampler="ode").positions, rtol=0, atol=2e-6)
        compared += 1
    assert compared >= 15, (compared, [c.stamp_s - T0 for c in live], demo.timestamps_s[:3] - T0)
    held = demo.state([f.key for f in spec.state])[:, -1]
    tau = np.asarray(demo.timestamps_s) - T0
    between = (tau > 1.0) & (tau < 1.4)  # the applied command is 0 here, the close press is held
    assert between.sum() >= 3 and np.all(held[between] == np.float32(1.2)), (tau, held)
    assert np.all(held[tau > 1.8] == np.float32(-1.5))


def test_no_rclpy_internal_attribute_is_overwritten(recorded, ckpt, ros_context, spinner):
    """Every adapter's own attributes stay clear of what rclpy's Node / LifecycleNode keep (rclpy 7.1.x:
    _subscriptions, _timers, _publishers, _clock, ...); overwriting one loses entities (e.g. the /clock
    subscription) and breaks destroy_node()."""
    import ast
    from pathlib import Path

    from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
    from rclpy.node import Node

    bare, lifecycle = Node("bare", context=ros_context), LifecycleNode("bare_lc", context=ros_context)
    reserved = set(dir(Node)) | set(dir(LifecycleNode)) | set(vars(bare)) | set(vars(lifecycle))
    bare.destroy_node()
    lifecycle.destroy_node()
    assert {"_subscriptions", "_timers", "_clock", "_parameters"} <= reserved  # what rclpy 7.1 keeps
    root = Path(__file__).resolve().parents[2] / "ros2_ws" / "src"
    adapters = sorted(root.glob("*/*/nodes/*.py"))
    assert len(adapters) >= 5
    clashes = []
    for path in adapters:
        for node in ast.walk(ast.parse(path.read_text())):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
                node, (ast.AnnAssign, ast.AugAssign)) else []
            for t in targets:
                if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name) and t.value.id == "self" \
                        and t.attr in reserved:
                    clashes.append(f"{path.name}:{node.lineno} self.{t.attr}")
    assert not clashes, clashes
    # and at run time: configure/cleanup/shutdown leave rclpy's own lists consistent (no double entries)
    policy = spinner.add(make_policy_node(ros_context, ckpt))
    clock_subs = [s for s in policy.subscriptions if s.topic_name == "/clock"]
    assert len(clock_subs) == 1  # use_sim_time: rclpy's own /clock subscription
    assert policy.trigger_configure() == TransitionCallbackReturn.SUCCESS
    subs = list(policy.subscriptions)
    assert len(subs) == len({id(s) for s in subs}) and clock_subs[0] in subs
    assert policy.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert [s for s in policy.subscriptions if s.topic_name == "/clock"] == clock_subs


def test_parameters_are_validated(recorded, ckpt, ros_context, spinner):
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    node = spinner.add(make_policy_node(ros_context, ckpt))
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    out_of_range = node.set_parameters([Parameter("nfe", value=0)])[0]
    assert not out_of_range.successful
    fixed = node.set_parameters([Parameter("rate_hz", value=5.0)])[0]
    assert not fixed.successful and "cannot change while the node runs" in fixed.reason
    wrong = node.set_parameters([Parameter("sampler", value="ddim")])[0]
    assert not wrong.successful and "does not apply to a temporal checkpoint" in wrong.reason
    ok = node.set_parameters([Parameter("nfe", value=4), Parameter("sampler", value="sde")])
    assert all(r.successful for r in ok) and (node.params.nfe, node.params.sampler) == (4, "sde")
    topic = node.set_parameters([Parameter("topics.follower", value="/elsewhere")])[0]
    assert not topic.successful and "topics are fixed while configured" in topic.reason
    assert node.get_parameter("topics.camera.front").value == "/cameras/front/image_raw"


def test_configure_fails_cleanly_without_a_usable_checkpoint(tmp_path, ros_context, spinner):
    from rclpy.lifecycle import TransitionCallbackReturn
    from rclpy.parameter import Parameter

    from tp_policy_node.nodes.policy_node import PolicyNode

    no_ckpt = spinner.add(PolicyNode(context=ros_context, parameter_overrides=[Parameter("autostart", value=False)]))
    assert no_ckpt.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert no_ckpt.params is None and not no_ckpt.has_parameter("topics.follower")
    pickle = tmp_path / "model.pt"
    pickle.write_bytes(b"\x80\x04fake")
    bad = spinner.add(PolicyNode(context=ros_context, parameter_overrides=[
        Parameter("autostart", value=False), Parameter("ckpt", value=str(pickle))]))
    assert bad.trigger_configure() == TransitionCallbackReturn.FAILURE
    # unconfigured, the checkpoint may be changed (and is only loaded at the next configure)
    assert no_ckpt.set_parameters([Parameter("ckpt", value=str(pickle))])[0].successful


def test_a_checkpoint_for_another_cell_is_refused(recorded, ckpt, ros_context, spinner, tmp_path):
    import yaml
    from rclpy.lifecycle import TransitionCallbackReturn

    from tp_wam_bridge.cell_spec import builtin_spec_path
    from tp_wam_bridge.config_io import read_mapping

    other = read_mapping(builtin_spec_path("cell_sim"))
    other["windows"]["horizon"] = 12
    other["windows"]["max_pad_before"] = 11
    other["windows"]["max_pad_after"] = 11
    path = tmp_path / "other_cell.yaml"
    path.write_text(yaml.safe_dump(other))
    node = spinner.add(make_policy_node(ros_context, ckpt, spec=str(path)))
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert node.params is None


def test_lifecycle_through_ros2_lifecycle_set(recorded, ckpt, ros_context, spinner, waiter, bag_player, ros_process,
                                              ros2_cli):
    """`ros2 run tp_policy_node policy` with autostart:=false, driven by `ros2 lifecycle set` like the README:
    configure, activate (a PolicyStatus at each 10 Hz tick of the recorded clock, and a chunk of 16 rows when
    the 8 executed rows of the newest are about to run out: the default receding horizon), deactivate (none),
    cleanup, shutdown; Ctrl-C ends it cleanly."""
    from tp_msgs.msg import PolicyStatus

    from tp_wam_bridge.msgs.convert import msg_to_policy_status
    from tp_wam_bridge.nodes.ros_qos import reliable

    ros2 = ros2_cli
    spec, bag, _ = recorded
    probe, chunks, lock, player = _chunk_probe("lifecycle_probe", bag, ros_context, spinner, bag_player)
    statuses = []
    probe.create_subscription(PolicyStatus, "/tp/policy_status",
                              lambda m: statuses.append(msg_to_policy_status(m)), reliable(100))
    policy = ros_process(["ros2", "run", "tp_policy_node", "policy", "--ros-args", "-p", f"ckpt:={ckpt}",
                          "-p", "autostart:=false", "-p", "nfe:=2", "-p", "use_sim_time:=true"], "policy")

    def state():
        out = ros2("lifecycle", "get", "--no-daemon", "/policy")
        return out.stdout.split()[0] if out.returncode == 0 and out.stdout.strip() else None

    def transition(name, goal):
        out = ros2("lifecycle", "set", "--no-daemon", "/policy", name)
        assert out.returncode == 0 and "Transitioning successful" in out.stdout, (name, out.stdout, out.stderr,
                                                                                  policy.output()[-2000:])
        assert state() == goal, (name, state())

    assert waiter(lambda: ("/policy/change_state", ["lifecycle_msgs/srv/ChangeState"])
                  in probe.get_service_names_and_types(), 60.0), policy.output()[-2000:]
    assert state() == "unconfigured"
    transition("configure", "inactive")
    assert waiter(lambda: probe.count_subscribers("/cameras/front/image_raw") > 0
                  and probe.count_subscribers("/follower/joint_states") > 0, 10.0)
    transition("activate", "active")
    assert waiter(lambda: probe.count_publishers("/tp/action_chunk") > 0
                  and probe.count_publishers("/tp/policy_status") > 0, 10.0)
    # On the recorded clock, 0.1 s (one tick) at a time; the clock moves on once the tick's status is in (or
    # after 10 s): the node's rate is counted in recorded time, however slow the machine is.
    def settle(prev_s, clock_s):
        waiter(lambda: bool(statuses) and statuses[-1].stamp_s >= clock_s - 1e-6, 10.0 if statuses else 1.0)

    player.play_lockstep(None, set(), stop_s=T0 + 2.5, step_s=0.1, settle=settle)
    assert waiter(lambda: bool(statuses) and statuses[-1].stamp_s >= T0 + 2.4, 5.0), policy.output()[-2000:]
    with lock:
        live = list(chunks)
    ticks = np.array([round((st.stamp_s - T0) * 10) for st in statuses])
    assert np.all(np.diff(ticks) >= 1) and np.median(np.diff(ticks)) == 1, ticks  # a status every 10 Hz tick
    assert len(live) >= 2 and all(c.positions.shape == (16, 9) for c in live), policy.output()[-3000:]
    published = [st for st in statuses if st.published]
    assert [st.last_sequence for st in published] == [c.sequence for c in live]
    assert all(st.replan == "execute" for st in statuses)
    for prev, nxt in zip(live, live[1:]):
        # receding horizon: the next chunk came 5-7 ticks later, before the 8 executed rows were used up
        assert 0.45 <= nxt.stamp_s - prev.stamp_s <= 0.75, [c.stamp_s - T0 for c in live]
    waiting = [st for st in statuses if not st.published and st.last_sequence >= 0 and not st.problem]
    assert waiting and all(0 < st.time_left_s <= 0.8 for st in waiting)
    transition("deactivate", "inactive")
    with lock:
        n = len(chunks)
    n_status = len(statuses)
    player.play_lockstep(None, set(), start_s=T0 + 2.5, step_s=0.1)
    with lock:
        assert len(chunks) == n
    assert len(statuses) == n_status  # inactive: no ticks, no liveness signal
    transition("cleanup", "unconfigured")
    transition("shutdown", "finalized")
    assert policy.alive()
    assert policy.stop() == 0
    out = policy.output()
    assert "Traceback" not in out and "RCLError" not in out, out[-3000:]
