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


def test_policy_publishes_chunks_from_recorded_inputs(recorded, ckpt, ros_context, spinner, waiter, bag_player):
    from rclpy.lifecycle import TransitionCallbackReturn
    from tp_msgs.msg import ActionChunk

    from tp_policy_node.data.bag_reader import BagSource
    from tp_policy_node.data.resampler import Resampler
    from tp_policy_node.policy.policy import Policy
    from tp_policy_node.serve.inputs import PolicyInputs, input_routes
    from tp_policy_node.serve.params import topic_defaults
    from tp_wam_bridge.msgs.convert import msg_to_chunk
    from tp_wam_bridge.msgs.typestore import jazzy_typestore
    from tp_wam_bridge.nodes.ros_qos import reliable, sensor_data

    spec, bag, _ = recorded
    probe = spinner.add(rclpy.create_node("probe", context=ros_context))
    chunks, lock = [], threading.Lock()

    def on_chunk(msg):
        with lock:
            chunks.append(msg_to_chunk(msg))

    probe.create_subscription(ActionChunk, "/tp/action_chunk", on_chunk, reliable(10))
    player = bag_player(probe, bag, lambda t: sensor_data() if t.startswith("/cameras") else reliable(100))
    node = spinner.add(make_policy_node(ros_context, ckpt))
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert waiter(lambda: probe.count_subscribers("/cameras/front/image_raw") > 0, 5.0)

    player.play(stop_s=T0 + 2.0)
    with lock:
        live = list(chunks)
    assert len(live) >= 5, f"only {len(live)} chunks in 2 s of recorded data at 10 Hz"
    for c in live:
        assert c.positions.shape == (16, 9) and c.joint_names == spec.state_names
        assert (c.first_future_index, c.execute_steps) == (2, 8)
        assert abs(c.stamp_s * 10 - round(c.stamp_s * 10)) < 1e-6 and T0 <= c.stamp_s < T0 + 2.0
        assert 0.0 <= c.inference_latency_s < 1.0
    assert [c.sequence for c in live] == sorted(c.sequence for c in live)
    # the chunk equals the policy run offline on the same recorded messages at the same tick
    offline = PolicyInputs(Resampler(spec))
    routes = input_routes(topic_defaults(spec))
    store = jazzy_typestore()
    with BagSource(bag) as src:
        for raw in src.messages():
            offline.on_message(raw.topic, store.deserialize_cdr(bytes(raw.data), raw.msgtype), None, routes)
    probe_chunk = live[len(live) // 2]
    obs = offline.resampler.observation(probe_chunk.stamp_s)
    expected = Policy.from_checkpoint(ckpt).act(obs, nfe=2, sampler="ode").positions
    np.testing.assert_allclose(probe_chunk.positions, expected, rtol=1e-5, atol=1e-7)

    # deactivate: no chunk while inactive, although the inputs keep coming
    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    with lock:
        n_before = len(chunks)
    player.play(start_s=T0 + 2.0, stop_s=T0 + 2.6)
    with lock:
        assert len(chunks) == n_before
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    player.play(start_s=T0 + 2.6)
    assert waiter(lambda: len(chunks) > n_before, 3.0)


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
