"""History augmentation (data.history_noise): the training windows' state history is displaced (one offset per
window and dimension on every row) and jittered (per row), the target future is left as the demo's, the other
random draws of a step are unchanged, and validation sees the clean history."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tp_policy_node.train.trainer import Trainer, history_perturbation
from tp_wam_bridge.config_io import ConfigError


def test_offset_is_shared_by_the_rows_and_jitter_is_not():
    gen = torch.Generator().manual_seed(0)
    offset = history_perturbation((4000, 16, 3), 0.1, 0.0, gen)
    assert torch.equal(offset, offset[:, :1].expand_as(offset))  # one displacement per window and dimension
    assert abs(float(offset[:, 0].std()) - 0.1) < 0.01
    both = history_perturbation((4000, 16, 3), 0.1, 0.02, gen)
    rows = both - both.mean(dim=1, keepdim=True)
    assert abs(float(rows.std()) - 0.02) < 0.003  # the jitter around each window's offset
    assert torch.count_nonzero(history_perturbation((2, 16, 3), 0.0, 0.0, gen)) == 0


def test_training_sees_the_displaced_history_and_validation_the_clean_one(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict, cameras=())
    path = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=4, length=30)
    policy = {"method": {"name": "temporal", "eps": 0.1, "source": "aligned"}, "network": "film_mlp",
              "film_mlp": {"width": 32, "blocks": 2, "time_embed_dim": 16}}
    noisy_cfg = {"path": str(path), "valid_fraction": 0.25, "history_noise": {"offset": 0.2, "jitter": 0.05}}
    clean_cfg = {**noisy_cfg, "history_noise": {"offset": 0.0, "jitter": 0.0}}  # the cpu preset's is on
    clean = Trainer(learn.tiny_config(path, policy=policy, data=clean_cfg), tmp_path / "clean")
    noisy = Trainer(learn.tiny_config(path, policy=policy, data=noisy_cfg), tmp_path / "noisy")
    pos_c, noise_c = clean._global_noise(2)
    pos_n, noise_n = noisy._global_noise(2)
    assert (pos_c == pos_n).all() and torch.equal(noise_c["lam"], noise_n["lam"])
    assert torch.equal(noise_c["z"], noise_n["z"])  # the method's draws do not move
    assert "history" not in noise_c and noise_n["history"].shape == (len(pos_n), 16, spec.state_dim)

    seen = []
    real = noisy.model.forward
    noisy.model.forward = lambda batch, noise: seen.append(batch["x0"].clone()) or real(batch, noise)
    noisy.train_step(2)
    clean_x0 = noisy.train_set.batch(pos_n)["x0"]
    torch.testing.assert_close(seen[0] - clean_x0, noise_n["history"])
    seen.clear()
    ema = noisy.ema.model  # validation runs the EMA weights
    real_ema = ema.forward
    ema.forward = lambda batch, noise: seen.append(batch["x0"].clone()) or real_ema(batch, noise)
    noisy.validation_loss()
    # Validation windows enter unperturbed: their x0 is a slice of the clean states.
    valid = noisy.valid_set.batch(np.arange(len(noisy.valid_set)))["x0"]
    assert all(any(torch.equal(x0, v) for v in valid) for x0 in seen[0][:4])

    with pytest.raises(ConfigError, match="history_noise.offset"):
        learn.tiny_config(path, policy=policy, data={**noisy_cfg, "history_noise": {"offset": -1.0}})
    with pytest.raises(ConfigError, match="history_noise.jitter: must be >= 0"):
        learn.tiny_config(path, policy=policy, data={**noisy_cfg, "history_noise": {"jitter": -0.1}})
