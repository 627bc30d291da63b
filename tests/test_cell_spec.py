"""Cell spec loading and validation: every bad case names the offending key."""

from __future__ import annotations

import pytest
import yaml

from tp_wam_bridge.cell_spec import CellSpec, load_cell_spec
from tp_wam_bridge.config_io import ConfigError, from_dict


def test_builtin_specs_load_and_share_topics():
    sim, real = load_cell_spec("cell_sim"), load_cell_spec("cell_real")
    assert sim.state_names == (
        "wam_j1", "wam_j2", "wam_j3", "wam_j4", "wam_j5", "wam_j6", "wam_j7", "bhand_spread_vel", "bhand_grasp_vel",
    )
    assert sim.state_dim == 9 and sim.low_dim_dim == 4 + 9  # hand joints + tool pose
    assert sim.windows.shift == 14
    # Same topics and layout: bags, datasets and checkpoints move between the two.
    assert [c.topic for c in sim.cameras] == [c.topic for c in real.cameras]
    assert (sim.follower.topic, sim.leader.topic, sim.hand.state.topic) == (
        real.follower.topic, real.leader.topic, real.hand.state.topic,
    )
    assert sim.topics == real.topics
    assert sim.mismatch(real) == []


def test_round_trip_through_json_and_yaml(sim_spec):
    assert CellSpec.from_json(sim_spec.to_json()) == sim_spec
    assert CellSpec.from_dict(yaml.safe_load(sim_spec.to_yaml())) == sim_spec


def test_load_from_file_names_the_file(tmp_path, sim_spec_dict):
    sim_spec_dict["windows"]["overlap"] = "two"
    path = tmp_path / "my_cell.yaml"
    path.write_text(yaml.safe_dump(sim_spec_dict))
    with pytest.raises(ConfigError) as err:
        load_cell_spec(path)
    assert str(path) in str(err.value) and "windows.overlap" in str(err.value)


def _expect(data, key_fragment):
    with pytest.raises(ConfigError) as err:
        from_dict(CellSpec, data)
    assert key_fragment in err.value.key, f"{key_fragment!r} not in key {err.value.key!r}: {err.value}"
    return err.value


def test_unknown_top_level_key(sim_spec_dict):
    sim_spec_dict["polcy_rate_hz"] = 10
    err = _expect(sim_spec_dict, "polcy_rate_hz")
    assert "unknown key" in str(err)


def test_unknown_nested_key(sim_spec_dict):
    sim_spec_dict["cameras"][1]["fsp"] = 30
    _expect(sim_spec_dict, "cameras[1].fsp")


def test_wrong_type(sim_spec_dict):
    sim_spec_dict["follower"]["rate_hz"] = "fast"
    err = _expect(sim_spec_dict, "follower.rate_hz")
    assert "expected float" in str(err)


def test_wrong_type_bool_is_not_an_int(sim_spec_dict):
    sim_spec_dict["windows"]["horizon"] = True
    _expect(sim_spec_dict, "windows.horizon")


def test_wrong_literal(sim_spec_dict):
    sim_spec_dict["cameras"][0]["transport"] = "h264"
    err = _expect(sim_spec_dict, "cameras[0].transport")
    assert "raw" in str(err) and "compressed" in str(err)


def test_overlap_not_below_horizon(sim_spec_dict):
    sim_spec_dict["windows"]["overlap"] = 16
    err = _expect(sim_spec_dict, "windows.overlap")
    assert "< horizon" in str(err)


def test_execute_longer_than_future(sim_spec_dict):
    sim_spec_dict["windows"]["execute"] = 15
    err = _expect(sim_spec_dict, "windows.execute")
    assert "horizon - overlap = 14" in str(err)


def test_duplicate_joint_names(sim_spec_dict):
    sim_spec_dict["follower"]["joints"][6] = "wam_j1"
    err = _expect(sim_spec_dict, "follower.joints")
    assert "wam_j1" in str(err)


def test_non_positive_rate(sim_spec_dict):
    sim_spec_dict["policy_rate_hz"] = 0
    _expect(sim_spec_dict, "policy_rate_hz")


def test_non_positive_camera_rate(sim_spec_dict):
    sim_spec_dict["cameras"][0]["fps"] = -30.0
    _expect(sim_spec_dict, "cameras[0].fps")


def test_missing_state_fields(sim_spec_dict):
    sim_spec_dict["state"] = []
    err = _expect(sim_spec_dict, "state")
    assert "missing state fields" in str(err)


def test_missing_required_key(sim_spec_dict):
    del sim_spec_dict["follower"]
    err = _expect(sim_spec_dict, "follower")
    assert "missing required key" in str(err)


def test_state_joint_not_in_source(sim_spec_dict):
    sim_spec_dict["state"][0]["joints"] = ["wam_j1", "wam_j9"]
    err = _expect(sim_spec_dict, "state[0].joints")
    assert "wam_j9" in str(err)


def test_unknown_conditioning_camera(sim_spec_dict):
    sim_spec_dict["conditioning"]["cameras"] = ["front", "top"]
    _expect(sim_spec_dict, "conditioning.cameras[1]")


def test_state_only_spec_is_valid(sim_spec_dict):
    sim_spec_dict["conditioning"] = {"low_dim": [], "cameras": []}
    spec = from_dict(CellSpec, sim_spec_dict)
    assert spec.policy_cameras == () and spec.low_dim_dim == 0


def test_mismatch_names_the_difference(sim_spec, sim_spec_dict):
    sim_spec_dict["state"] = sim_spec_dict["state"][:1]
    other = from_dict(CellSpec, sim_spec_dict)
    problems = sim_spec.mismatch(other)
    assert any("state columns" in p for p in problems)


def test_the_jpeg_camera_spec_of_the_camera_jobs_is_cell_sim_but_for_the_transport():
    """docs/results/cameras/cell_sim_jpeg_tool.yaml (the camera main jobs record JPEG bags) is a copy of cell_sim:
    it may differ in the cameras' transport and topic only, so a checkpoint trained on it runs on cell_sim.
    (cell_sim_jpeg.yaml is the first camera runs' cell, before the tool pose joined the conditioning.)"""
    import dataclasses
    from pathlib import Path

    jpeg = load_cell_spec(Path(__file__).resolve().parents[1] / "docs/results/cameras/cell_sim_jpeg_tool.yaml")
    sim = load_cell_spec("cell_sim")
    assert [c.transport for c in jpeg.cameras] == ["compressed", "compressed"]
    assert [c.topic for c in jpeg.cameras] == [f"{c.topic}/compressed" for c in sim.cameras]
    raw = dataclasses.replace(jpeg, cameras=tuple(dataclasses.replace(c, transport="raw", topic=s.topic)
                                                  for c, s in zip(jpeg.cameras, sim.cameras)))
    assert raw == sim and sim.mismatch(jpeg) == []


def test_the_built_in_camera_job_spec_is_cell_sim_with_jpeg_and_the_held_hand_command():
    """cell_sim_jpeg_held (the main job's default cell) is cell_sim but for the cameras' transport and topic and
    the state's hand command field (`held`, the last press): a checkpoint on it refuses cell_sim, naming the field,
    and the policy's columns and cameras are the same."""
    import dataclasses

    held = load_cell_spec("cell_sim_jpeg_held")
    sim = load_cell_spec("cell_sim")
    assert [c.transport for c in held.cameras] == ["compressed", "compressed"]
    assert [c.topic for c in held.cameras] == [f"{c.topic}/compressed" for c in sim.cameras]
    assert [(f.source, f.field) for f in held.state] == [("follower", "position"), ("hand_command_applied", "held")]
    assert held.state_names == sim.state_names and held.conditioning == sim.conditioning
    problems = sim.mismatch(held)
    assert len(problems) == 1 and "hand_command_applied.held" in problems[0], problems
    raw = tuple(dataclasses.replace(c, transport="raw", topic=s.topic) for c, s in zip(held.cameras, sim.cameras))
    as_sim = dataclasses.replace(held, state=sim.state, cameras=raw)
    assert as_sim == sim
