"""Live input routing and the tick's no-chunk decisions, fed with messages from a real synthetic bag."""

from __future__ import annotations

import numpy as np
import pytest

from tp_policy_node.data.bag_reader import BagSource
from tp_policy_node.data.resampler import Resampler
from tp_policy_node.data.synthetic_bags import SyntheticBagOptions, replace_fields, restamp, write_synthetic_bag
from tp_policy_node.serve.inputs import PolicyInputs, input_routes
from tp_policy_node.serve.params import topic_defaults
from tp_policy_node.serve.ticker import PolicyTicker, TickSettings
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.msgs.typestore import jazzy_typestore

T0 = 1_700_000_000.0


@pytest.fixture(scope="module")
def bag(tmp_path_factory, sim_spec):
    path = tmp_path_factory.mktemp("inputs") / "demo"
    return write_synthetic_bag(path, sim_spec, SyntheticBagOptions(duration_s=2.0, image_size=(64, 48), t0_s=T0))


def messages(bag_path):
    store = jazzy_typestore()
    with BagSource(bag_path) as src:
        for raw in src.messages():
            yield raw.topic, raw.log_time_ns * 1e-9, store.deserialize_cdr(bytes(raw.data), raw.msgtype)


def test_routes_cover_what_the_spec_reads(sim_spec):
    routes = input_routes(topic_defaults(sim_spec))
    assert routes == {
        "/follower/joint_states": ("joint", "follower"),
        "/bhand/joint_states": ("joint", "hand"),
        "/bhand/command_applied": ("applied", ""),
        "/cameras/front/image_raw": ("image", "front"),
        "/cameras/wrist/image_raw": ("image", "wrist"),
    }


def test_routed_messages_give_the_same_observation_as_direct_pushes(bag, sim_spec):
    routes = input_routes(topic_defaults(sim_spec))
    live = PolicyInputs(Resampler(sim_spec))
    direct = Resampler(sim_spec)
    for topic, log_s, msg in messages(bag):
        assert live.on_message(topic, msg, log_s, routes) is None
        kind, name = routes.get(topic, (None, None))
        if kind == "joint":
            direct.push_joint_state(name, cv.joint_state_to_arrays(msg, sim_spec.source_joints(name)))
        elif kind == "applied":
            direct.push_hand_command_applied(cv.msg_to_hand_command(msg))
        elif kind == "image":
            direct.push_image(name, cv.stamp_to_s(msg.header.stamp), cv.image_to_rgb(msg))
    ready = live.resampler.ready_time_s()
    assert ready is not None and ready == direct.ready_time_s() and ready > T0 + 1.5
    a, b = live.resampler.observation(ready), direct.observation(ready)
    np.testing.assert_array_equal(a.state_history, b.state_history)
    np.testing.assert_array_equal(a.images["front"], b.images["front"])
    assert a.state_history.shape == (16, 9) and a.images["wrist"].shape == (2, 48, 64, 3)
    assert live.received["follower"] > 900 and sum(live.refused.values()) == 0


def test_bad_messages_are_refused_with_the_input_named(bag, sim_spec):
    inputs = PolicyInputs(Resampler(sim_spec))
    routes = input_routes(topic_defaults(sim_spec))
    follower = [m for t, _, m in messages(bag) if t == "/follower/joint_states"][:3]
    assert inputs.on_message("/follower/joint_states", follower[0], None, routes) is None
    dup = inputs.on_message("/follower/joint_states", follower[0], None, routes)
    assert "follower" in dup and "duplicated stamp" in dup
    renamed = replace_fields(follower[1], name=[f"x{i}" for i in range(7)])
    problem = inputs.on_joint_state("follower", renamed, None, "/follower/joint_states")
    assert "follower (/follower/joint_states): message refused" in problem and "lacks joints" in problem
    nan = replace_fields(follower[2], position=np.full(7, np.nan))
    assert "not finite" in inputs.on_joint_state("follower", nan, None, "/follower/joint_states")
    images = [m for t, _, m in messages(bag) if t == "/cameras/front/image_raw"][:1]
    bad = replace_fields(images[0], encoding="yuv422")
    assert "camera front" in inputs.on_image("front", bad, None, "/cameras/front/image_raw")
    assert inputs.refused["follower"] == 3 and inputs.refused["camera front"] == 1


def test_tick_names_missing_and_stale_inputs(bag, sim_spec):
    routes = input_routes(topic_defaults(sim_spec))
    inputs = PolicyInputs(Resampler(sim_spec))
    clock = {"now": T0}
    ticker = PolicyTicker(None, inputs, clock=lambda: clock["now"])  # no policy: these ticks never reach it
    settings = TickSettings(max_input_delay_s=0.3)
    out = ticker.tick(settings)
    assert out.chunk is None and "no data yet from" in out.problem and "camera front" in out.problem
    # everything but the wrist camera
    for topic, log_s, msg in messages(bag):
        if topic != "/cameras/wrist/image_raw":
            inputs.on_message(topic, msg, log_s, routes)
    out = ticker.tick(settings)
    assert out.problem.startswith("no data yet from camera wrist (/cameras/wrist/image_raw)")
    assert out.key == "missing camera wrist"
    # the wrist camera stopped after 0.5 s: stale, named
    for topic, log_s, msg in messages(bag):
        if topic == "/cameras/wrist/image_raw" and log_s < T0 + 0.5:
            inputs.on_message(topic, msg, log_s, routes)
    clock["now"] = T0 + 2.0
    out = ticker.tick(settings)
    assert out.chunk is None and out.key == "stale camera wrist"
    assert "stale input camera wrist (/cameras/wrist/image_raw)" in out.problem and "limit 0.300 s" in out.problem


def test_restamped_frame_in_the_past_is_refused(bag, sim_spec):
    inputs = PolicyInputs(Resampler(sim_spec))
    frames = [m for t, _, m in messages(bag) if t == "/cameras/front/image_raw"][:2]
    assert inputs.on_image("front", frames[1]) is None
    back = inputs.on_image("front", restamp(frames[0], T0 - 1.0))
    assert "camera front" in back and "goes back" in back
