"""Policy node parameters: required ckpt, ranges, live changes, topics from the checkpoint's spec, throttling."""

from __future__ import annotations

import pytest

from tp_policy_node.serve.params import (
    PolicyNodeParams,
    check_sampler,
    check_topics,
    execute_steps_for,
    topic_defaults,
)
from tp_policy_node.serve.throttle import WarningThrottle
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.serve.params import apply_updates, param_specs, params_from_values


def test_declared_parameters_and_defaults():
    specs = {s.name: s for s in param_specs(PolicyNodeParams)}
    for name in ("ckpt", "device", "nfe", "sampler", "noise_scale", "execute_steps", "rate_hz"):
        assert name in specs
    p = params_from_values(PolicyNodeParams, {})
    assert (p.nfe, p.rate_hz, p.execute_steps, p.sampler, p.device) == (10, 10.0, 0, "", "cpu")
    assert {n for n, s in specs.items() if s.dynamic} == {"nfe", "sampler", "noise_scale", "execute_steps"}
    assert (specs["nfe"].min_value, specs["nfe"].max_value) == (1, 1000)


def test_ckpt_is_required_at_configure():
    p = params_from_values(PolicyNodeParams, {})
    with pytest.raises(ConfigError, match="ckpt: required"):
        p.require_ckpt()
    params_from_values(PolicyNodeParams, {"ckpt": "/runs/x"}).require_ckpt()


@pytest.mark.parametrize(
    "values, message",
    [
        ({"nfe": 0}, "nfe: 0 is below the minimum 1"),
        ({"sampler": "euler"}, "sampler: 'euler' is not one of"),
        ({"noise_scale": -0.5}, "noise_scale: -0.5 is below the minimum 0.0"),
        ({"rate_hz": 0.0}, "rate_hz: 0.0 is below the minimum 0.1"),
        ({"device": "gpu0"}, "device: 'gpu0' is not a torch device"),
        ({"nfe": 2.5}, "nfe: expected int"),
    ],
)
def test_bad_parameters_are_named(values, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        params_from_values(PolicyNodeParams, values)


def test_live_changes():
    p = params_from_values(PolicyNodeParams, {"ckpt": "/runs/x"})
    p2 = apply_updates(p, {"nfe": 4, "sampler": "sde", "noise_scale": 0.5}, running=True)
    assert (p2.nfe, p2.sampler, p2.noise_scale) == (4, "sde", 0.5)
    for fixed in ({"ckpt": "/runs/y"}, {"rate_hz": 5.0}, {"device": "cuda"}):
        with pytest.raises(ConfigError, match="cannot change while the node runs"):
            apply_updates(p, fixed, running=True)


def test_execute_steps_default_and_limit(sim_spec):
    p = params_from_values(PolicyNodeParams, {})
    assert execute_steps_for(p, sim_spec) == 8  # the checkpoint's K (8 of 16)
    assert execute_steps_for(params_from_values(PolicyNodeParams, {"execute_steps": 14}), sim_spec) == 14
    with pytest.raises(ConfigError, match="execute_steps: 15 does not fit a chunk of horizon 16 after overlap 2"):
        execute_steps_for(params_from_values(PolicyNodeParams, {"execute_steps": 15}), sim_spec)


def test_sampler_must_fit_the_method():
    check_sampler(params_from_values(PolicyNodeParams, {"sampler": "sde"}), "temporal")
    check_sampler(params_from_values(PolicyNodeParams, {"sampler": ""}), "ddpm")
    with pytest.raises(ConfigError, match="sampler: 'sde' does not apply to a cfm checkpoint"):
        check_sampler(params_from_values(PolicyNodeParams, {"sampler": "sde"}), "cfm")
    with pytest.raises(ConfigError, match="'ode' does not apply to a ddpm"):
        check_sampler(params_from_values(PolicyNodeParams, {"sampler": "ode"}), "ddpm")


def test_topics_default_to_the_checkpoint_spec(sim_spec, sim_spec_dict):
    topics = topic_defaults(sim_spec)
    assert topics == {
        "topics.follower": "/follower/joint_states",
        "topics.hand": "/bhand/joint_states",
        "topics.hand_command_applied": "/bhand/command_applied",
        "topics.camera.front": "/cameras/front/image_raw",
        "topics.camera.wrist": "/cameras/wrist/image_raw",
        "topics.action_chunk": "/tp/action_chunk",
        "topics.policy_status": "/tp/policy_status",
        "topics.arbitration": "/tp/arbitration",
    }
    # a state-only spec (no cameras, no hand conditioning) subscribes to less
    sim_spec_dict["conditioning"] = {"low_dim": [], "cameras": []}
    small = topic_defaults(CellSpec.from_dict(sim_spec_dict))
    assert set(small) == {"topics.follower", "topics.hand_command_applied", "topics.action_chunk",
                          "topics.policy_status", "topics.arbitration"}
    with pytest.raises(ConfigError, match="topics.follower: '' is not a topic name"):
        check_topics({"topics.follower": ""})


def test_throttle_logs_first_then_one_per_period_with_count():
    t = WarningThrottle(2.0)
    assert t.check("stale camera front", 0.0) == ""
    assert all(t.check("stale camera front", 0.1 * k) is None for k in range(1, 15))
    assert t.check("another input", 0.5) == ""  # a different problem is news
    msg = t.check("stale camera front", 2.0)
    assert msg is not None and "14 similar warnings suppressed" in msg
    t.clear()
    assert t.check("stale camera front", 2.1) == ""
