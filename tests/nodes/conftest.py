"""Fixtures for the node-core tests: a small untrained checkpoint of the simulated cell (real files)."""

from __future__ import annotations

import numpy as np
import pytest


def write_tiny_checkpoint(path, spec, method: str = "temporal", seed: int = 0):
    """A real checkpoint (safetensors + JSON) of an untrained small policy for `spec`: fast to load and run."""
    import dataclasses

    import torch

    from tp_policy_node.checkpoint import write_checkpoint
    from tp_policy_node.data.layout import DataLayout
    from tp_policy_node.data.normalizer import Normalizer
    from tp_policy_node.policy.config import EncoderConfig, UNetConfig, preset
    from tp_policy_node.policy.model import PolicyModel

    torch.manual_seed(seed)
    cfg = preset("cpu", method)
    cfg = dataclasses.replace(
        cfg,
        network="unet",
        unet=UNetConfig(down_dims=(16, 32), kernel_size=5, n_groups=8, time_embed_dim=16),
        encoder=EncoderConfig(width=8, stages=2, num_keypoints=8, feature_dim=16, resize=(32, 32), crop=(28, 28)),
    )
    layout = DataLayout.from_spec(spec)
    model = PolicyModel(cfg, layout)
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(256, layout.state_dim)) * 0.3
    low = rng.normal(size=(256, layout.low_dim_dim))
    meta = {
        "method": model.method.to_dict(),
        "policy_config": cfg.to_dict(),
        "layout": layout.to_dict(),
        "cell_spec": spec.to_dict(),
        "normalizers": {"state": Normalizer.fit(states, names=layout.state_names).to_dict(),
                        "low_dim": Normalizer.fit(low).to_dict()},
        "weights": {"kind": "raw"},
    }
    return write_checkpoint(path, meta, model.state_dict())


@pytest.fixture(scope="session")
def tiny_ckpt(tmp_path_factory, sim_spec):
    return write_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny", sim_spec)


@pytest.fixture()
def one_torch_thread():
    """Tiny models run fastest on one thread, and a shared CI machine is not oversubscribed (restored after)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def tiny_checkpoint_writer():
    """write_tiny_checkpoint(path, spec) -> checkpoint dir, for a test that needs a checkpoint of another spec."""
    return write_tiny_checkpoint
