"""The follower's tool pose as conditioning (`source: follower_tool`, in cell_sim and cell_real): forward
kinematics of the resampled follower joints, written by the converter and computed live by the same Resampler,
refused where it cannot be."""

from __future__ import annotations

import numpy as np
import pytest

from tp_policy_node.data.converter import convert_bags
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.resampler import NotReady, Resampler
from tp_policy_node.data.windows import observation_at
from tp_policy_node.serve.params import topic_defaults
from tp_wam_bridge.cell_spec import TOOL_POSE_COLUMNS, CellSpec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.model.wam import follower_model, tool_pose_features


def _tool_spec(sim_spec_dict, joints=None) -> CellSpec:
    """cell_sim (which conditions on the whole tool pose), its tool-pose field reduced to `joints` if given."""
    low = sim_spec_dict["conditioning"]["low_dim"]
    field = next(f for f in low if f["source"] == "follower_tool")
    assert field["key"] == "follower_tool_pose"
    if joints:
        field["joints"] = joints
    return CellSpec.from_dict(sim_spec_dict)


def test_the_tool_pose_is_the_forward_kinematics_of_the_follower_joints():
    q = np.array([0.3, 0.9, -0.2, 1.7, 0.4, -0.5, 0.8])
    pos, rot = follower_model().fk(q)
    f = tool_pose_features(q)
    assert f.shape == (len(TOOL_POSE_COLUMNS),)
    np.testing.assert_allclose(f[:3], pos)
    np.testing.assert_allclose(f[3:6], rot[:, 0])
    np.testing.assert_allclose(f[6:9], rot[:, 2])
    assert not np.allclose(tool_pose_features(q + 0.1), f)


def test_the_converter_writes_the_tool_pose_and_the_live_resampler_computes_the_same(make_bag, tmp_path,
                                                                                    sim_spec_dict, push_bag):
    spec = _tool_spec(sim_spec_dict)
    assert DataLayout.from_spec(spec).low_dim_names[-9:] == tuple(f"follower_tool_pose.{c}" for c in TOOL_POSE_COLUMNS)
    assert "topics.follower" in topic_defaults(spec)
    bag = make_bag("demo", spec=spec, duration_s=2.0, image_size=(64, 48))
    out = tmp_path / "ds.hdf5"
    summary = convert_bags([bag], spec, out, progress=False)
    assert summary["totals"]["demos"] == 1, summary["bags"][0]
    with DatasetFile(out) as ds:
        demo = ds.load_demo(ds.demo_names[0])
    q, tool = demo.obs["follower_joint_pos"], demo.obs["follower_tool_pose"]
    assert tool.shape == (len(q), 9)
    for i in range(0, len(q), 5):  # the row's own resampled joints through the kinematics
        np.testing.assert_allclose(tool[i], tool_pose_features(q[i].astype(np.float64)), atol=1e-6)
    assert np.ptp(tool[:, :3], axis=0).max() > 1e-3  # the synthetic arm moves, so does its tool

    live = Resampler(spec)
    push_bag(live, spec, bag)
    compared = 0
    for i, t in enumerate(demo.timestamps_s[spec.windows.obs_window:], start=spec.windows.obs_window):
        obs = live.observation(float(t))
        assert not isinstance(obs, NotReady), obs
        np.testing.assert_array_equal(obs.low_dim.astype(np.float32), observation_at(demo, i, spec).low_dim)
        compared += 1
    assert compared >= 10


def test_a_subset_of_the_tool_pose_and_bad_uses_of_it(sim_spec_dict):
    import copy

    spec = _tool_spec(copy.deepcopy(sim_spec_dict), joints=["tool_z"])
    assert spec.low_dim_dim == 4 + 1
    r = Resampler(spec)
    assert set(r.inputs) >= {"follower", "hand"}
    bad = copy.deepcopy(sim_spec_dict)
    bad["state"].append({"key": "tool", "source": "follower_tool", "field": "position"})
    with pytest.raises(ConfigError, match="conditioning only"):
        CellSpec.from_dict(bad)
    with pytest.raises(ConfigError, match="tool_w"):
        _tool_spec(copy.deepcopy(sim_spec_dict), joints=["tool_w"])
