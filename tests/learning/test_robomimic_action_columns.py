"""A genuine Robomimic file whose commanded gripper lives only in `actions`: the state takes those columns by index
range ('actions[7:8]'), without copying the file, and a Temporal Policy trains and acts on it."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from tp_policy_node.train.trainer import Trainer
from tp_wam_bridge.config_io import ConfigError, to_dict


def robomimic_with_gripper_command(path: Path) -> Path:
    """obs/ holds joint positions and the measured finger opening; actions = 7 joint targets + the gripper
    command (-1 open, +1 close), as robosuite's joint-position controllers record them."""
    rng = np.random.default_rng(1)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = '{"env_name": "Lift"}'
        for i in range(3):
            n = 30
            g = data.create_group(f"demo_{i}")
            q = np.cumsum(rng.normal(0, 0.05, (n, 7)), axis=0)
            command = np.where(np.arange(n) >= 12 + i, 1.0, -1.0)
            opening = np.clip(np.cumsum(-0.004 * command), -0.04, 0.04) + 0.04  # lags the command, saturates
            g.create_dataset("obs/robot0_joint_pos", data=q)
            g.create_dataset("obs/robot0_gripper_qpos", data=np.stack([opening, -opening], 1))
            g.create_dataset("obs/agentview_image", data=rng.integers(0, 255, (n, 16, 16, 3), dtype=np.uint8))
            g.create_dataset("actions", data=np.concatenate([q + 0.01, command[:, None]], axis=1))
    return path


def _config(learn, path, state_keys, low_dim_keys=("robot0_gripper_qpos",)):
    from tp_policy_node.train.config import build_train_config

    user = to_dict(learn.tiny_config(path, "temporal", steps=3))
    user["data"]["robomimic"] = {"state_keys": list(state_keys), "low_dim_keys": list(low_dim_keys),
                                 "camera_keys": ["agentview_image"]}
    return build_train_config(user)


def test_state_columns_from_actions_by_index_range_train_and_act(tmp_path, learn):
    from tp_policy_node.data.dataset_file import DatasetFile
    from tp_policy_node.data.layout import DataLayout, RobomimicKeys
    from tp_policy_node.data.windows import observation_at
    from tp_policy_node.policy.policy import Policy

    path = robomimic_with_gripper_command(tmp_path / "lift.hdf5")
    keys = RobomimicKeys(state_keys=("robot0_joint_pos", "actions[7:8]"), low_dim_keys=("robot0_gripper_qpos",),
                         camera_keys=("agentview_image",))
    with DatasetFile(path) as ds:
        layout = DataLayout.from_robomimic(keys, ds)
        demo = ds.load_demo("demo_1", list(layout.state_keys))
        with h5py.File(path, "r") as f:
            raw = f["data/demo_1"]
            want = np.concatenate([raw["obs/robot0_joint_pos"][()], raw["actions"][:, 7:8]], axis=1)
    assert layout.state_dim == 8 and layout.state_names[-1] == "actions.7"
    np.testing.assert_array_equal(demo.state(layout.state_keys), want)  # the command, not the measured opening
    cfg = _config(learn, path, keys.state_keys)
    Trainer(cfg, tmp_path / "run").run()
    policy = Policy.from_checkpoint(tmp_path / "run")
    assert policy.layout.state_names == layout.state_names and policy.layout.low_dim_dim == 2
    with DatasetFile(path) as ds:
        full = ds.load_demo("demo_0", list(policy.layout.state_keys) + ["robot0_gripper_qpos", "agentview_image"])
    out = policy.act(observation_at(full, 10, policy.layout))
    assert out.positions.shape == (16, 8) and np.all(np.isfinite(out.positions))


@pytest.mark.parametrize("key,match", [("actions[7:9]", r"'actions\[7:9\]' names columns 7..8 of 'actions', which "
                                                        r"has 8 columns"),
                                       ("action[7:8]", r"obs keys \['action\[7:8\]'\] not in the file")])
def test_a_bad_action_range_names_the_key_and_the_width(tmp_path, learn, key, match):
    path = robomimic_with_gripper_command(tmp_path / "lift.hdf5")
    with pytest.raises(ConfigError, match=match):
        Trainer(_config(learn, path, ("robot0_joint_pos", key)), tmp_path / "run")
