"""Helpers for the learning-library tests: tiny cell specs, real HDF5 datasets, tiny training configs."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from tp_policy_node.data.dataset_file import DatasetWriter
from tp_policy_node.train.config import build_train_config
from tp_wam_bridge.cell_spec import TOOL_POSE_COLUMNS, CellSpec
from tp_wam_bridge.model.wam import tool_pose_features

IMAGE_SIZE = 16


def tiny_spec(sim_spec_dict: dict, cameras=("front",), size: int = IMAGE_SIZE, low_dim: bool = True) -> CellSpec:
    """The simulated cell's spec with small policy images, a chosen camera subset and optional low-dim."""
    d = copy.deepcopy(sim_spec_dict)
    for cam in d["cameras"]:
        cam["policy_width"] = cam["policy_height"] = size
    d["conditioning"]["cameras"] = list(cameras)
    if not low_dim:
        d["conditioning"]["low_dim"] = []
    return CellSpec.from_dict(d)


def with_derived(obs: dict, spec: CellSpec) -> dict:
    """`obs` with the fields a cell derives from others: the tool pose from the follower joints, as the converter
    writes it (data/resampler.py)."""
    for f in spec.conditioning.low_dim:
        if f.source == "follower_tool":
            keep = [TOOL_POSE_COLUMNS.index(c) for c in spec.field_columns(f)]
            obs[f.key] = np.stack([tool_pose_features(q)[keep] for q in np.asarray(obs["follower_joint_pos"], float)])
    return obs


def demo_arrays(spec: CellSpec, n: int, rng: np.random.Generator, phase: float = 0.0) -> dict:
    """A smooth synthetic demo: joints follow sines, the hand command steps, images brighten with the phase."""
    t = np.arange(n) * 0.1
    obs = {
        "follower_joint_pos": 0.5 * np.sin(t[:, None] * (0.5 + 0.2 * np.arange(7)) + phase),
        "hand_command_applied": np.where(t[:, None] > t[-1] / 2, 1.0, 0.0) * np.array([[0.0, 0.8]]),
    }
    if spec.conditioning.low_dim:
        obs["hand_joint_pos"] = np.tile(np.linspace(0, 1, n)[:, None], (1, 4)) + 0.01 * rng.normal(size=(n, 4))
    for cam in spec.policy_cameras:
        base = (np.linspace(0, 200, n)[:, None, None, None] + 30 * phase).astype(np.int64)
        noise = rng.integers(0, 40, (n, cam.policy_height, cam.policy_width, 3))
        obs[cam.obs_key] = np.clip(base + noise, 0, 255).astype(np.uint8)
    return with_derived(obs, spec)


def write_dataset(path, spec: CellSpec, demos: int = 4, length: int = 40, seed: int = 0):
    rng = np.random.default_rng(seed)
    with DatasetWriter(path, spec) as w:
        for i in range(demos):
            w.add_demo(demo_arrays(spec, length, rng, phase=0.7 * i), np.arange(length) * 0.1 + 100.0)
    return path


def tiny_config(path, method: str = "temporal", steps: int = 6, **over):
    """A tiny network and a few steps: fast enough for unit tests on 2 CPU cores."""
    user = {
        "preset": "cpu",
        "data": {"path": str(path), "valid_fraction": 0.25},
        "policy": {
            "method": {"name": method},
            "network": "unet",
            "unet": {"down_dims": [16, 32], "time_embed_dim": 16, "n_groups": 8},
            "encoder": {"width": 8, "stages": 2, "num_keypoints": 4, "feature_dim": 8, "resize": None,
                        "crop": [12, 12]},
        },
        "batch_size": 8,
        "steps": steps,
        "log_every": 1,
        "val_every": 3,
        "val_batches": 1,
        "ckpt_every": 3,
        "optim": {"lr": 1e-3, "warmup_steps": 2},
        "progress": False,
    }
    for key, value in over.items():
        user[key] = value
    return build_train_config(user)


TOY_MODE = 0.6


def toy_two_modes(n: int, gen):
    """x1 = x0 + (+TOY_MODE or -TOY_MODE) on one axis (+ taken 65 %), the source x0 a point per sample: one Euler
    step of a drift fitted to it returns the conditional mean 0.3 TOY_MODE, the many-step ODE ends on a mode."""
    import torch

    x0 = torch.randn(n, 1, 2, generator=gen)
    sign = (torch.rand(n, 1, 1, generator=gen) < 0.65).float() * 2 - 1
    x1 = x0 + TOY_MODE * sign * torch.tensor([1.0, 0.0]) + 0.02 * torch.randn(n, 1, 2, generator=gen)
    return x0, x1


@pytest.fixture()
def tiny_dataset(tmp_path, sim_spec_dict):
    spec = tiny_spec(sim_spec_dict)
    return write_dataset(tmp_path / "tiny.hdf5", spec), spec


@pytest.fixture(scope="session")
def learn():
    """The helpers above as a fixture (test modules cannot import conftest under --import-mode=importlib)."""
    from types import SimpleNamespace

    return SimpleNamespace(
        tiny_spec=tiny_spec, demo_arrays=demo_arrays, write_dataset=write_dataset, tiny_config=tiny_config,
        toy_two_modes=toy_two_modes, toy_mode=TOY_MODE, with_derived=with_derived,
    )


@pytest.fixture(autouse=True)
def single_thread_torch():
    """The tests' networks are tiny: one intra-op thread is faster, and far faster on a shared, loaded machine
    (measured 4x), than two threads spinning against other processes. Restored afterwards."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
