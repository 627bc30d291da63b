"""The hand command as a held button (cell spec field `held` of hand_command_applied).

A bag whose applied command is two presses (close 0.5-0.8 s, open 2.0-2.3 s, 0 in between, as an operator's
button gives) converts to a step on the `held` spec and to the pulses on the `velocity` one; the live
resampler gives the converter's held value at every tick; a reset (mode change) keeps the last press; a spec
on one field does not pass for the other.
"""

from __future__ import annotations

import numpy as np
import pytest

from tp_policy_node.data.converter import convert_bags
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.resampler import GridRow, Resampler, held_command
from tp_policy_node.data.synthetic_bags import SyntheticBagOptions, replace_fields
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.msgs.convert import HandCommandData, JointSample

T0 = SyntheticBagOptions().t0_s
CLOSE, OPEN = 1.2, -1.5


def _press(tau_s: float) -> float:
    return CLOSE if 0.5 <= tau_s < 0.8 else OPEN if 2.0 <= tau_s < 2.3 else 0.0


def _held_expected(tau_s: float) -> float:
    return 0.0 if tau_s < 0.5 else CLOSE if tau_s < 2.0 else OPEN


def _held_spec(sim_spec_dict) -> CellSpec:
    data = sim_spec_dict
    data["state"][1] = {"key": "hand_command_held", "source": "hand_command_applied", "field": "held"}
    return CellSpec.from_dict(data)


def _button_bag(make_bag, spec):
    def presses(topic, i, stamp, msg):
        if topic == spec.hand.applied_topic:
            return replace_fields(msg, spread_velocity_rad_s=0.0, grasp_velocity_rad_s=_press(stamp - T0))
        return msg

    return make_bag("button", edit=presses, duration_s=3.0)


def test_held_command_is_the_last_nonzero_press_per_column():
    held = np.zeros(2)
    out = []
    for cmd in ([0, 0], [0, 1.2], [0, 0], [0.3, 0], [0, -1.5], [0, 0]):
        held = held_command(np.array(cmd, dtype=float), held)
        out.append(held.tolist())
    assert out == [[0, 0], [0, 1.2], [0, 1.2], [0.3, 1.2], [0.3, -1.5], [0.3, -1.5]]


def test_a_button_bag_converts_to_a_step_on_held_and_to_pulses_on_velocity(make_bag, tmp_path, sim_spec,
                                                                          sim_spec_dict, push_bag):
    held_spec = _held_spec(sim_spec_dict)
    bag = _button_bag(make_bag, sim_spec)
    columns = {}
    for name, spec in (("velocity", sim_spec), ("held", held_spec)):
        out = tmp_path / f"{name}.hdf5"
        summary = convert_bags([bag], spec, out, progress=False, config=None)
        assert summary["totals"]["demos"] == 1, summary["bags"][0]
        with DatasetFile(out) as ds:
            demo = ds.load_demo(ds.demo_names[0])
            columns[name] = (np.asarray(demo.timestamps_s) - T0, demo.state(ds.state_keys())[:, 7:])
    tau, held = columns["held"]
    tau_v, velocity = columns["velocity"]
    np.testing.assert_array_equal(tau, tau_v)
    away = np.array([min(abs(t - b) for b in (0.5, 0.8, 2.0, 2.3)) > 0.03 for t in tau])
    np.testing.assert_array_equal(held[away, 1], np.float32([_held_expected(t) for t in tau[away]]))
    np.testing.assert_array_equal(velocity[away, 1], np.float32([_press(t) for t in tau[away]]))
    assert np.all(held[:, 0] == 0.0)
    # Between the presses the applied command is 0 and the held one the close press.
    between = away & (tau > 0.9) & (tau < 1.9)
    assert between.sum() >= 8 and np.all(velocity[between, 1] == 0.0) and np.all(held[between, 1] == np.float32(CLOSE))

    # Live, message by message as the node receives them: the converter's value at every tick.
    live = Resampler(held_spec)
    seen = []

    def check():
        ready = live.ready_time_s()
        while len(seen) < len(tau) and ready is not None and tau[len(seen)] + T0 <= ready:
            row = live.row(live.tick_of(tau[len(seen)] + T0), images=False)
            assert isinstance(row, GridRow), row
            seen.append(row.state[7:].astype(np.float32))

    push_bag(live, held_spec, bag, after=check)
    assert len(seen) == len(tau)
    np.testing.assert_array_equal(np.array(seen), held.astype(np.float32))


def _push(r, spec, i, grasp):
    t = T0 + i * 0.02
    r.push_joint_state("follower", JointSample(t, spec.follower.joints, np.zeros(7)))
    r.push_joint_state("hand", JointSample(t, spec.hand.state.joints, np.zeros(4)))
    r.push_hand_command_applied(HandCommandData(t, 0.0, grasp))
    for cam in ("front", "wrist"):
        r.push_image(cam, t, np.full((240, 320, 3), i % 251, np.uint8))


def test_a_reset_forgets_the_history_but_keeps_the_last_press(sim_spec_dict):
    spec = _held_spec(sim_spec_dict)
    r = Resampler(spec)
    for i in range(50):
        _push(r, spec, i, CLOSE if i == 10 else 0.0)
    row = r.row(r.tick_of(T0 + 0.9), images=False)
    assert isinstance(row, GridRow), row
    assert row.state[8] == CLOSE
    r.reset()  # e.g. the operator took over and handed back
    for i in range(50, 100):
        _push(r, spec, i, 0.0)
    row = r.row(r.tick_of(T0 + 1.9), images=False)
    assert isinstance(row, GridRow), row
    assert row.state[8] == CLOSE


def test_held_is_the_hand_commands_field_only_and_specs_on_either_field_differ(sim_spec, sim_spec_dict):
    held_spec = _held_spec(sim_spec_dict)
    assert held_spec.state_names == sim_spec.state_names  # the bridge executes both as velocity commands
    problems = held_spec.mismatch(sim_spec)
    assert any("hand_command_applied.held" in p and "hand_command_applied.velocity" in p for p in problems), problems
    bad = dict(sim_spec_dict)
    bad["state"] = [{"key": "follower_joint_pos", "source": "follower", "field": "held"}]
    with pytest.raises(ConfigError, match=r"state\[0\]\.field.*hand command"):
        CellSpec.from_dict(bad)
