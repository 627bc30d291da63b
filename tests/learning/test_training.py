"""Training: exact resume, DDP equivalence (2 gloo processes on 127.0.0.1), bad data refused, logs written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import yaml

from tp_policy_node.checkpoint import TRAIN_STATE_FILE, read_tensors, resolve_checkpoint_dir
from tp_policy_node.train.trainer import Trainer, global_batch_positions
from tp_wam_bridge.config_io import to_dict

REPO = Path(__file__).resolve().parents[2]


def losses(run_dir: Path) -> list[tuple]:
    recs = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
    return [(r["step"], r["loss"], r["lr"], r["grad_norm"], r.get("val_loss")) for r in recs]


def raw_weights(run_dir: Path) -> dict[str, torch.Tensor]:
    tensors = read_tensors(resolve_checkpoint_dir(run_dir) / TRAIN_STATE_FILE)
    return {k: v for k, v in tensors.items() if k.startswith("model.")}


def test_batches_cover_every_window_once_per_epoch():
    seen = np.concatenate([global_batch_positions(s, 8, 20, seed=3) for s in range(5)])  # 40 = 2 epochs
    assert sorted(seen[:20]) == list(range(20)) and sorted(seen[20:]) == list(range(20))
    assert not np.array_equal(seen[:20], seen[20:])
    np.testing.assert_array_equal(global_batch_positions(2, 8, 20, seed=3), seen[16:24])


@pytest.mark.parametrize("method", ["temporal", "ddpm"])
def test_resume_repeats_the_uninterrupted_loss_curve(tmp_path, tiny_dataset, learn, method):
    path, _ = tiny_dataset
    cfg = learn.tiny_config(path, method, steps=8)
    full = Trainer(cfg, tmp_path / "full")
    full.run()
    # Interrupted after step 5: the newest checkpoint is step 3; resuming recomputes steps 4..8.
    part = Trainer(cfg, tmp_path / "part")
    part.run(stop_at=5)
    assert resolve_checkpoint_dir(tmp_path / "part").name == "step_0000003"
    resumed = Trainer(cfg, tmp_path / "part", resume=True)
    assert resumed.start_step == 3
    resumed.run()
    assert losses(tmp_path / "part") == losses(tmp_path / "full")
    a, b = raw_weights(tmp_path / "full"), raw_weights(tmp_path / "part")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    for name in ("log.csv", "loss.png", "train_config.yaml"):
        assert (tmp_path / "part" / name).is_file()
    saved = yaml.safe_load((tmp_path / "part" / "train_config.yaml").read_text())
    assert saved == to_dict(cfg)


def test_ddp_two_processes_equal_one_process_on_the_combined_batch(tmp_path, tiny_dataset, learn):
    path, _ = tiny_dataset
    cfg = learn.tiny_config(path, "temporal", steps=4, ckpt_every=4, val_every=4, dtype="float64")
    cfg_file = tmp_path / "cfg.yaml"
    cfg_file.write_text(yaml.safe_dump(to_dict(cfg)))
    Trainer(cfg, tmp_path / "single").run()
    env = dict(os.environ, WORLD_SIZE="2", TP_DIST_INIT_METHOD=f"file://{tmp_path / 'rendezvous'}",
               GLOO_SOCKET_IFNAME="lo", MASTER_ADDR="127.0.0.1", OMP_NUM_THREADS="1")
    procs = [
        subprocess.Popen(
            [sys.executable, str(REPO / "tools" / "train.py"), "--config", str(cfg_file), "--out",
             str(tmp_path / "ddp"), "--threads", "1", "--no-progress"],
            env=dict(env, RANK=str(r), LOCAL_RANK=str(r)), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True,
        )
        for r in range(2)
    ]
    outs = [p.communicate(timeout=120)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    single, ddp = raw_weights(tmp_path / "single"), raw_weights(tmp_path / "ddp")
    assert single.keys() == ddp.keys()
    worst = max(float((single[k] - ddp[k]).abs().max()) for k in single)
    assert worst < 1e-9, worst  # float64: rounding differences (float32 ones are amplified by Adam)
    changed = max(float((single[k] - raw_weights_init(cfg, k)).abs().max()) for k in list(single)[:3])
    assert changed > 1e-4  # the parameters really moved in those 4 steps


def raw_weights_init(cfg, key):
    from tp_policy_node.policy.model import PolicyModel

    torch.manual_seed(cfg.seed)
    from tp_policy_node.data.dataset_file import DatasetFile
    from tp_policy_node.train.trainer import dataset_layout

    with DatasetFile(cfg.data.path) as ds:
        layout, _ = dataset_layout(ds, cfg.data)
    return PolicyModel(cfg.policy, layout).state_dict()[key.removeprefix("model.")]


def robomimic_file(path: Path, bad: str | None = None) -> Path:
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift"})
        for i in range(3):
            n = 30
            g = data.create_group(f"demo_{i}")
            q = np.cumsum(rng.normal(0, 0.05, (n, 7)), axis=0)
            grip = np.zeros((n, 2))
            obj = rng.normal(size=(n, 10))
            img = rng.integers(0, 255, (n, 16, 16, 3), dtype=np.uint8)
            if bad == "nan" and i == 1:
                q[7, 3] = np.nan
            if bad == "inf" and i == 2:
                obj[12, 0] = np.inf
            g.create_dataset("obs/robot0_joint_pos", data=q)
            g.create_dataset("obs/robot0_gripper_qpos", data=grip)
            g.create_dataset("obs/object", data=obj)
            g.create_dataset("obs/agentview_image", data=img)
            g.create_dataset("actions", data=np.zeros((n, 7)))
    return path


def robomimic_config(learn, path, **over):
    keys = {"state_keys": ["robot0_joint_pos", "robot0_gripper_qpos"], "low_dim_keys": ["object"],
            "camera_keys": ["agentview_image"]}
    cfg = learn.tiny_config(path, "temporal", steps=3, **over)
    user = to_dict(cfg)
    user["data"]["robomimic"] = keys
    from tp_policy_node.train.config import build_train_config

    return build_train_config(user)


def test_genuine_robomimic_layout_trains_and_acts(tmp_path, learn):
    from tp_policy_node.data.dataset_file import DatasetFile
    from tp_policy_node.data.windows import observation_at
    from tp_policy_node.policy.policy import Policy

    path = robomimic_file(tmp_path / "lift.hdf5")
    cfg = robomimic_config(learn, path)
    Trainer(cfg, tmp_path / "run").run()
    policy = Policy.from_checkpoint(tmp_path / "run")
    assert policy.spec is None and policy.layout.state_dim == 9 and policy.layout.low_dim_dim == 10
    assert policy.layout.rate_hz == 20.0 and [c.name for c in policy.layout.cameras] == ["agentview"]
    with DatasetFile(path) as ds:
        demo = ds.load_demo("demo_0")
    out = policy.act(observation_at(demo, 10, policy.layout))
    assert out.positions.shape == (16, 9) and np.all(np.isfinite(out.positions))


@pytest.mark.parametrize("bad,match", [("nan", r"demo_1 state .*NaN or Inf in rows \[7\]"),
                                       ("inf", r"demo_2 low-dim .*NaN or Inf in rows \[12\]")])
def test_nan_or_inf_in_training_data_is_refused(tmp_path, learn, bad, match):
    path = robomimic_file(tmp_path / "bad.hdf5", bad=bad)
    cfg = robomimic_config(learn, path, data={"path": str(path), "valid_fraction": 0.0})
    with pytest.raises(ValueError, match=match):
        Trainer(cfg, tmp_path / "run")


def test_our_file_without_robomimic_keys_needs_no_config_but_a_robomimic_file_does(tmp_path, learn):
    from tp_wam_bridge.config_io import ConfigError

    path = robomimic_file(tmp_path / "r.hdf5")
    with pytest.raises(ConfigError, match="carries no cell spec.*data.robomimic"):
        Trainer(learn.tiny_config(path), tmp_path / "run")
