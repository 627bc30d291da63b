"""The learning options of issue 17: the FiLM-MLP drift network, the conditioning encoder, still-window dropping."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tp_policy_node.checkpoint import POLICY_JSON, resolve_checkpoint_dir
from tp_policy_node.data.dataset_file import DatasetFile, DatasetWriter
from tp_policy_node.data.windows import observation_at
from tp_policy_node.models.film_mlp import FiLMMLP
from tp_policy_node.policy.policy import Policy
from tp_policy_node.policy.processing import observation_batch
from tp_policy_node.train.trainer import Trainer
from tp_wam_bridge.config_io import ConfigError

FILM_MLP = {"network": "film_mlp", "film_mlp": {"width": 32, "blocks": 2, "time_embed_dim": 16}}
ENCODER = {"width": 8, "stages": 2, "num_keypoints": 4, "feature_dim": 8, "resize": None, "crop": [12, 12]}


def _policy_cfg(network: dict | None = None, cond_hidden=(), method: str = "temporal") -> dict:
    return {"method": {"name": method}, "unet": {"down_dims": [16, 32], "time_embed_dim": 16, "n_groups": 8},
            "encoder": {**ENCODER, "cond_hidden": list(cond_hidden)}, **(network or {})}


def _train(tmp_path, learn, spec_dict, policy: dict, steps=3, name="run", cameras=("front",)):
    spec = learn.tiny_spec(spec_dict, cameras=cameras)
    path = learn.write_dataset(tmp_path / f"{name}.hdf5", spec, demos=3, length=30)
    trainer = Trainer(learn.tiny_config(path, steps=steps, policy=policy), tmp_path / name)
    trainer.run()
    with DatasetFile(path) as ds:
        demo = ds.load_demo("demo_0")
    return trainer, spec, demo


@pytest.mark.parametrize("method", ["temporal", "cfm"])
def test_film_mlp_with_a_conditioning_encoder_trains_saves_and_acts(tmp_path, learn, sim_spec_dict, method):
    trainer, spec, demo = _train(tmp_path, learn, sim_spec_dict, _policy_cfg(FILM_MLP, (24, 12), method))
    assert isinstance(trainer.model.net, FiLMMLP) and trainer.model.encoder.out_dim == 12
    policy = Policy.from_checkpoint(tmp_path / "run")
    assert isinstance(policy.model.net, FiLMMLP) and policy.config.encoder.cond_hidden == (24, 12)
    ema, loaded = trainer.ema.model.state_dict(), policy.model.state_dict()
    assert ema.keys() == loaded.keys() and all(torch.equal(ema[k], loaded[k]) for k in ema)
    obs = observation_at(demo, 15, spec)
    out = policy.act(obs, nfe=3, return_trajectory=True)
    assert out.positions.shape == (16, 9) and len(out.trajectory) == 4 and np.all(np.isfinite(out.positions))
    # The ONNX Runtime body (the same export path as the U-Net's) gives the eager chunk.
    ort = Policy.from_checkpoint(tmp_path / "run", backend="onnx")
    np.testing.assert_allclose(ort.act(obs, nfe=3, generator=5).positions,
                               policy.act(obs, nfe=3, generator=5).positions, rtol=0, atol=1e-4)


def test_film_mlp_hoisted_field_equals_its_plain_forward(tmp_path, learn, sim_spec_dict):
    _train(tmp_path, learn, sim_spec_dict, _policy_cfg(FILM_MLP, (16,)))
    policy = Policy.from_checkpoint(tmp_path / "run")
    model = policy.model
    with DatasetFile(tmp_path / "run.hdf5") as ds:
        demo = ds.load_demo("demo_1")
    batch = observation_batch(observation_at(demo, 9, policy.spec), policy.layout, policy.state_norm,
                              policy.low_dim_norm, policy.config.encoder)
    with torch.no_grad():
        x0, cond = model.source(batch), model.encode(batch)
        fast, plain = model.make_field(x0, cond, {}), model.plain_field(x0, cond)
        x = torch.randn_like(x0)
        for lam in (0.0, 0.4, 1.0):
            torch.testing.assert_close(fast(x, lam), plain(x, lam), rtol=1e-5, atol=1e-5)


def test_film_mlp_sees_the_whole_chunk_and_the_source():
    torch.manual_seed(0)
    net = FiLMMLP(horizon=8, sample_dim=3, source_dim=3, obs_dim=5, width=32, blocks=2, time_embed_dim=8).eval()
    x, src, obs, lam = torch.randn(2, 8, 3), torch.randn(2, 8, 3), torch.randn(2, 5), torch.tensor([0.3, 0.7])
    base = net(x, lam, src, obs)
    # One input row changes every output row (no receptive-field limit) and the source and observation count.
    x2 = x.clone()
    x2[:, -1] += 1.0
    assert (net(x2, lam, src, obs) - base).abs().amax(dim=-1).min() > 0
    assert not torch.allclose(net(x, lam, src + 1.0, obs), base)
    assert not torch.allclose(net(x, lam, src, obs + 1.0), base)
    with pytest.raises(ValueError, match="expects"):
        net(torch.randn(2, 7, 3), lam, torch.randn(2, 7, 3), obs)


def test_bad_network_options_are_refused_naming_the_key(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict)
    path = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=2, length=30)
    for policy, key in ((_policy_cfg({"network": "transformer"}), "network"),
                        (_policy_cfg({"network": "film_mlp", "film_mlp": {"dropout": 1.5}}), "dropout"),
                        (_policy_cfg(None, (0,)), "cond_hidden")):
        with pytest.raises(ConfigError, match=key):
            learn.tiny_config(path, policy=policy)
    with pytest.raises(ConfigError, match="keep_fraction"):
        learn.tiny_config(path, data={"path": str(path), "still": {"threshold": 0.1, "keep_fraction": 2.0}})


def _still_dataset(path, spec, rng, with_derived):
    """Demos that move, then hold perfectly still for 20 ticks, then move again."""
    with DatasetWriter(path, spec) as w:
        for i in range(3):
            n = 60
            t = np.arange(n) * 0.1
            hold = (t >= 2.0) & (t < 4.0)
            phase = np.where(t < 2.0, t, np.where(hold, 2.0, t - 2.0))
            joints = 0.5 * np.sin(phase[:, None] * (0.5 + 0.2 * np.arange(7)) + 0.7 * i)
            obs = {"follower_joint_pos": joints, "hand_command_applied": np.zeros((n, 2)),
                   "hand_joint_pos": np.zeros((n, 4)) + 0.01 * rng.normal(size=(n, 4))}
            for cam in spec.policy_cameras:
                obs[cam.obs_key] = rng.integers(0, 255, (n, cam.policy_height, cam.policy_width, 3), dtype=np.uint8)
            w.add_demo(with_derived(obs, spec), t + 100.0)
    return path


def test_still_windows_are_found_and_dropped_by_the_configured_fraction(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict)
    path = _still_dataset(tmp_path / "still.hdf5", spec, np.random.default_rng(0), learn.with_derived)
    base = Trainer(learn.tiny_config(path), tmp_path / "all")
    still = base.train_set.still_windows(1e-6)
    # Still exactly when the state at t equals every future state t+1 .. t+d (the last state repeated past the
    # end, as the windows pad): inside the hold, and at the very last tick.
    d = base.layout.windows.shift
    with DatasetFile(path) as ds:
        joints = {i: ds.load_demo(name).obs["follower_joint_pos"] for i, name in enumerate(base.train_names)}
    expected = np.array([
        all(np.abs(joints[i][min(t + k, len(joints[i]) - 1)] - joints[i][t]).max() < 1e-9 for k in range(1, d + 1))
        for i, t in base.train_set.ticks
    ])
    np.testing.assert_array_equal(still, expected)
    assert expected.sum() > 2 * len(joints) and not expected.all()
    dropped = Trainer(learn.tiny_config(path, data={"path": str(path), "valid_fraction": 0.25,
                                                    "still": {"threshold": 1e-6, "keep_fraction": 0.0}}),
                      tmp_path / "none")
    assert dropped.still_dropped == still.sum() and len(dropped.train_set) == len(base.train_set) - still.sum()
    assert not dropped.train_set.still_windows(1e-6).any()
    # Every moving window is still there, and a validation set is never thinned.
    assert {tuple(x) for x in dropped.train_set.ticks} == {tuple(x) for x in base.train_set.ticks[~still]}
    assert len(dropped.valid_set) == len(base.valid_set)
    half = Trainer(learn.tiny_config(path, data={"path": str(path), "valid_fraction": 0.25,
                                                 "still": {"threshold": 1e-6, "keep_fraction": 0.5}}),
                   tmp_path / "half")
    assert 0 < half.still_dropped < still.sum()
    result = dropped.run()
    meta = json.loads((resolve_checkpoint_dir(result.checkpoint) / POLICY_JSON).read_text())
    assert meta["dataset"]["still_windows_dropped"] == int(still.sum())


def test_temporal_policy_conditions_on_its_newest_states_beyond_the_aligned_source(tmp_path, learn, sim_spec_dict):
    """`policy.state_cond_steps: 8`: the aligned source carries only the two newest states; the conditioning
    vector also reads rows -8..-1 of the history (how long the arm has been still), and nothing older."""
    cfg = {**_policy_cfg(FILM_MLP, (16,)), "method": {"name": "temporal", "source": "aligned"}, "state_cond_steps": 8}
    _, spec, demo = _train(tmp_path, learn, sim_spec_dict, cfg, cameras=())
    policy = Policy.from_checkpoint(tmp_path / "run")
    model = policy.model
    assert model.state_cond_steps == 8 and policy.config.state_cond_steps == 8
    batch = observation_batch(observation_at(demo, 20, spec), policy.layout, policy.state_norm,
                              policy.low_dim_norm, policy.config.encoder)
    with torch.no_grad():
        base_cond, base_source = model.encode(batch), model.source(batch)
        for row, seen in ((-5, True), (-8, True), (-9, False), (-12, False)):
            x0 = batch["x0"].clone()
            x0[:, row] += 0.5
            moved = {**batch, "x0": x0}
            torch.testing.assert_close(model.source(moved), base_source)  # the source never sees these rows
            assert (not torch.allclose(model.encode(moved), base_cond)) == seen, row
