"""The policy tick with a real (small, untrained) checkpoint: chunks from recorded inputs, stamps, latency."""

from __future__ import annotations

import numpy as np
import pytest

from tp_policy_node.data.bag_reader import BagSource
from tp_policy_node.data.resampler import Resampler
from tp_policy_node.data.synthetic_bags import SyntheticBagOptions, write_synthetic_bag
from tp_policy_node.policy.policy import Policy
from tp_policy_node.serve.inputs import PolicyInputs, input_routes
from tp_policy_node.serve.params import PolicyNodeParams, noise_scale_for, topic_defaults
from tp_policy_node.serve.recorded import action_error, run_policy_on_bag
from tp_policy_node.serve.ticker import PolicyTicker, TickSettings, default_sampler
from tp_wam_bridge.msgs.typestore import jazzy_typestore
from tp_wam_bridge.serve.params import params_from_values

T0 = 1_700_000_000.0
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def bag(tmp_path_factory, sim_spec):
    path = tmp_path_factory.mktemp("tick") / "demo"
    return write_synthetic_bag(path, sim_spec, SyntheticBagOptions(duration_s=2.5, image_size=(64, 48), t0_s=T0))


@pytest.fixture(scope="module")
def policy(tiny_ckpt):
    return Policy.from_checkpoint(tiny_ckpt)


def feed(bag, inputs, spec, until_s):
    routes = input_routes(topic_defaults(spec))
    store = jazzy_typestore()
    with BagSource(bag) as src:
        for raw in src.messages():
            t = raw.log_time_ns * 1e-9
            if t > until_s:
                break
            inputs.on_message(raw.topic, store.deserialize_cdr(bytes(raw.data), raw.msgtype), t, routes)


def test_tick_publishes_a_chunk_of_the_newest_complete_observation(bag, policy, sim_spec):
    inputs = PolicyInputs(Resampler(sim_spec))
    clock = {"now": T0 + 1.52}
    feed(bag, inputs, sim_spec, clock["now"])
    ticker = PolicyTicker(policy, inputs, clock=lambda: clock["now"])
    out = ticker.tick(TickSettings(nfe=2, sampler="ode", noise_scale=None))
    assert out.problem is None, out.problem
    chunk = out.chunk
    ready = inputs.resampler.ready_time_s()
    assert chunk.stamp_s == ready == out.observation_s
    assert abs(chunk.stamp_s * 10 - round(chunk.stamp_s * 10)) < 1e-6  # on the 10 Hz grid
    assert chunk.positions.shape == (16, 9) and chunk.joint_names == sim_spec.state_names
    assert (chunk.first_future_index, chunk.execute_steps, chunk.step_period_s) == (2, 8, pytest.approx(0.1))
    assert chunk.inference_latency_s == pytest.approx(clock["now"] - chunk.stamp_s)
    # the same observation through the policy directly gives the same (deterministic ODE) chunk
    direct = policy.act(inputs.resampler.observation(ready), nfe=2, sampler="ode")
    np.testing.assert_allclose(chunk.positions, direct.positions, rtol=1e-6, atol=1e-9)
    # nothing new since: no chunk, and no warning either
    again = ticker.tick(TickSettings(nfe=2))
    assert again.chunk is None and again.problem is None and ticker.skipped_no_new == 1
    # newer data: the next chunk, next sequence number, execute_steps overridden
    clock["now"] = T0 + 1.75
    feed(bag, inputs, sim_spec, clock["now"])
    nxt = ticker.tick(TickSettings(nfe=2, execute_steps=5))
    assert nxt.chunk.sequence == chunk.sequence + 1 and nxt.chunk.stamp_s > chunk.stamp_s
    assert nxt.chunk.execute_steps == 5


def test_a_nan_input_is_refused_and_the_ticks_go_on(bag, policy, sim_spec):
    from tp_policy_node.data.synthetic_bags import replace_fields, restamp

    inputs = PolicyInputs(Resampler(sim_spec))
    feed(bag, inputs, sim_spec, T0 + 1.0)
    nan_msg = restamp(replace_fields(_first(bag, "/bhand/joint_states"), position=np.full(4, np.nan)), T0 + 0.99)
    assert "not finite" in inputs.on_joint_state("hand", nan_msg, T0 + 1.0, "/bhand/joint_states")
    out = PolicyTicker(policy, inputs, clock=lambda: T0 + 1.0).tick(TickSettings(nfe=2))
    assert out.chunk is not None and np.all(np.isfinite(out.chunk.positions))


def _first(bag, topic):
    store = jazzy_typestore()
    with BagSource(bag) as src:
        raw = next(iter(src.messages([topic])))
        return store.deserialize_cdr(bytes(raw.data), raw.msgtype)


def test_policy_on_a_recorded_bag_and_its_action_error(bag, policy):
    import dataclasses

    run = run_policy_on_bag(bag, policy, settings=TickSettings(nfe=2), every=3)
    assert run.ticks >= 8 and len(run.chunks) >= run.ticks - 2
    # only the very first tick(s), before every stream has delivered, give no chunk
    assert all(k.startswith("missing ") for k in run.problems), run.problems
    err = action_error(run)
    assert err.names == run.spec.state_names and err.chunks == len(run.chunks)
    assert err.steps > 0 and len(err.rms_by_step) == 8 and all(np.isfinite(err.rms))
    assert "rms by step ahead (1..8)" in err.table()
    # the reference is aligned tick by tick: a chunk made of the recorded rows has no error at all...
    rate = run.spec.policy_rate_hz
    perfect = []
    for c in run.chunks:
        rows = [run.reference.get(int(round(t * rate)), np.zeros(9)) for t in c.row_times_s()]
        perfect.append(dataclasses.replace(c, positions=np.stack(rows)))
    assert max(action_error(dataclasses.replace(run, chunks=perfect)).rms) == 0.0
    # ... and the same rows one tick late do
    late = [dataclasses.replace(c, stamp_s=c.stamp_s + 0.1) for c in perfect]
    assert max(action_error(dataclasses.replace(run, chunks=late)).rms) > 1e-3


def test_noise_scale_only_for_the_sde_sampler(policy):
    assert default_sampler(policy) == "ode"
    p = params_from_values(PolicyNodeParams, {"noise_scale": 0.7})
    assert noise_scale_for(p, default_sampler(policy)) is None
    assert noise_scale_for(params_from_values(PolicyNodeParams, {"sampler": "sde", "noise_scale": 0.7}), "ode") == 0.7


def test_replay_tool_with_a_checkpoint(bag, tiny_ckpt, tmp_path, capsys):
    import importlib.util
    import json
    from pathlib import Path

    tool_path = Path(__file__).resolve().parents[2] / "tools" / "replay.py"
    spec = importlib.util.spec_from_file_location("replay_tool_ckpt", tool_path)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    out = tmp_path / "r.json"
    assert tool.main([str(bag), "--ckpt", str(tiny_ckpt), "--nfe", "2", "--every", "4", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "tracking error of simulated follower" in text and "policy action error over" in text
    report = json.loads(out.read_text())
    assert report["policy"]["chunks"] >= 4 and report["tracking"]["samples"] > 500


def test_with_the_execute_schedule_a_chunk_comes_when_the_rows_run_out(bag, policy, sim_spec):
    """The node's tick with its default schedule: a chunk, then none while its 8 executed rows last, the next at
    the last tick before they could run out (time left below the measured delay + one tick)."""
    from tp_policy_node.serve.replan import ReplanSchedule
    from tp_policy_node.serve.ticker import NOT_DUE

    inputs = PolicyInputs(Resampler(sim_spec))
    schedule = ReplanSchedule("execute", 0.1)
    ticker = PolicyTicker(policy, inputs, clock=lambda: clock["now"], schedule=schedule)
    clock = {"now": T0}
    published = []  # (tick time, chunk, the lead the schedule had before it)
    for k in range(15):  # 1.5 s of 10 Hz ticks, fed as the streams arrive
        clock["now"] = T0 + 1.002 + 0.1 * k
        feed(bag, inputs, sim_spec, clock["now"])
        lead = schedule.lead_s()
        out = ticker.tick(TickSettings(nfe=2, sampler="ode", noise_scale=None))
        if out.chunk is not None:
            ticker.delivered(out.chunk, clock["now"])  # the node publishes at once, then its status
            published.append((clock["now"], out.chunk, lead))
        status = ticker.status(out, clock["now"])
        assert status.tick == k + 1 and status.replan == "execute"
        if out.chunk is not None:
            assert status.published and status.last_sequence == out.chunk.sequence
            assert status.time_left_s == pytest.approx(out.chunk.stamp_s + 0.8 - clock["now"])
        else:
            assert out.key == NOT_DUE and out.problem is None and not status.published
            assert status.time_left_s >= schedule.lead_s() - 1e-9
    assert 2 <= len(published) <= 3  # one per 5-7 ticks, not one per tick
    for (_, prev, _), (t, nxt, lead) in zip(published, published[1:]):
        left = prev.stamp_s + 0.8 - t  # the previous chunk's executed rows left when the next one came
        assert lead - 0.1 - 1e-9 <= left < lead
        assert nxt.sequence == prev.sequence + 1


def test_an_observation_found_not_due_is_not_used_later(bag, policy, sim_spec):
    """A tick that found no chunk due consumes its observation: a later tick on the same (now older) observation
    runs no inference; the next new observation does (the harness's ticks each have a new one)."""
    from tp_policy_node.serve.replan import ReplanSchedule

    inputs = PolicyInputs(Resampler(sim_spec))
    clock = {"now": T0 + 1.502}
    feed(bag, inputs, sim_spec, clock["now"])
    schedule = ReplanSchedule("execute", 0.1, lead_s=0.3)
    ticker = PolicyTicker(policy, inputs, clock=lambda: clock["now"], schedule=schedule)
    first = ticker.tick(TickSettings(nfe=2))
    ticker.delivered(first.chunk, clock["now"])
    end = first.chunk.stamp_s + 0.8
    clock["now"] = end - 0.31  # not due yet (0.31 s left > 0.3)
    feed(bag, inputs, sim_spec, clock["now"])
    ready = inputs.resampler.ready_time_s()
    assert ticker.tick(TickSettings(nfe=2)).key == "not due"
    clock["now"] = end - 0.29  # due now, but nothing new arrived since: no inference on the old observation
    out = ticker.tick(TickSettings(nfe=2))
    assert out.chunk is None and out.key == "no new observation" and inputs.resampler.ready_time_s() == ready
    clock["now"] = end - 0.18
    feed(bag, inputs, sim_spec, clock["now"])
    out = ticker.tick(TickSettings(nfe=2))
    assert out.chunk is not None and out.chunk.stamp_s > ready
