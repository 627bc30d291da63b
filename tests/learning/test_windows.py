"""Exact window indices, edge padding, execution slice, normalizer round trip, train/serve windowing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tp_policy_node.data.dataset_file import DatasetFile, DemoArrays
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.normalizer import Normalizer, NormalizerConfig
from tp_policy_node.data.sequence_dataset import WindowDataset
from tp_policy_node.data.windows import (
    execution_slice,
    obs_indices,
    observation_at,
    sample_ticks,
    source_indices,
    target_indices,
)
from tp_policy_node.policy.config import EncoderConfig
from tp_policy_node.policy.processing import observation_batch
from tp_wam_bridge.cell_spec import WindowSpec

W = WindowSpec()  # H = 16, o = 2, K = 8, To = 2, pads 15 / 15


def counting_demo(n: int, spec, with_derived) -> DemoArrays:
    """A demo whose state column 0 is the tick index, so windows can be read off directly."""
    t = np.arange(n, dtype=np.float64)
    obs = {
        "follower_joint_pos": np.stack([t + 0.1 * j for j in range(7)], 1),
        "hand_command_applied": np.stack([t, -t], 1),
        "hand_joint_pos": np.stack([t] * 4, 1),
    }
    for cam in spec.policy_cameras:
        obs[cam.obs_key] = (np.arange(n)[:, None, None, None] * np.ones((1, cam.policy_height, cam.policy_width, 3))
                            ).astype(np.uint8)
    return DemoArrays("demo_0", with_derived(obs, spec), t * 0.1 + 5.0, {})


def test_windows_follow_method_md():
    assert W.shift == 14
    t, n = 30, 100
    np.testing.assert_array_equal(source_indices(t, n, W), np.arange(15, 31))  # s[t-H+1 .. t]
    np.testing.assert_array_equal(target_indices(t, n, W), np.arange(29, 45))  # s[t-1 .. t+14]
    np.testing.assert_array_equal(obs_indices(t, n, W), [29, 30])
    # x1[0:o] re-predicts the last o known states; x1[o:o+K] are s[t+1 .. t+8].
    x1 = target_indices(t, n, W)
    np.testing.assert_array_equal(x1[: W.overlap], [t - 1, t])
    np.testing.assert_array_equal(x1[execution_slice(W)], np.arange(t + 1, t + 9))


def test_edge_padding_repeats_first_and_last_state():
    n = 20
    np.testing.assert_array_equal(source_indices(0, n, W), np.zeros(16, dtype=int))
    np.testing.assert_array_equal(source_indices(3, n, W), [0] * 13 + [1, 2, 3])
    np.testing.assert_array_equal(target_indices(10, n, W), [9] + list(range(10, 20)) + [19] * 5)
    np.testing.assert_array_equal(obs_indices(0, n, W), [0, 0])


def test_padding_limits_select_the_sample_ticks():
    n = 40
    np.testing.assert_array_equal(sample_ticks(n, W), np.arange(0, 40))  # pads 15/15 allow every tick
    tight = WindowSpec(max_pad_before=0, max_pad_after=0)
    np.testing.assert_array_equal(sample_ticks(n, tight), np.arange(15, 40 - 14))
    for t in sample_ticks(n, tight):
        assert np.all(np.diff(source_indices(int(t), n, tight)) == 1)
        assert np.all(np.diff(target_indices(int(t), n, tight)) == 1)
    some = WindowSpec(max_pad_before=3, max_pad_after=5)
    ticks = sample_ticks(n, some)
    assert ticks[0] == 12 and ticks[-1] == 40 - 14 + 5 - 1
    assert len(sample_ticks(10, tight)) == 0


def test_observation_at_and_training_batch_agree(sim_spec_dict, learn):
    spec = learn.tiny_spec(sim_spec_dict, cameras=("front", "wrist"))
    demo = counting_demo(50, spec, learn.with_derived)
    layout = DataLayout.from_spec(spec)
    obs = observation_at(demo, 3, spec)
    assert obs.stamp_s == pytest.approx(5.3)
    np.testing.assert_array_equal(obs.state_history[:, 0], [0] * 13 + [1, 2, 3])
    np.testing.assert_array_equal(obs.low_dim[:, 0], [2, 3])
    assert set(obs.images) == {"front", "wrist"} and obs.images["front"].shape == (2, 16, 16, 3)
    np.testing.assert_array_equal(obs.images["wrist"][:, 0, 0, 0], [2, 3])
    # The very same tensors whether cut by the training dataset or built from observation_at (train/serve).
    state_norm = Normalizer.fit(demo.state(layout.state_keys))
    low_norm = Normalizer.fit(demo.state(layout.low_dim_keys))
    ds = WindowDataset([demo], layout, state_norm, low_norm)
    enc = EncoderConfig(resize=None, crop=None)
    for t in (0, 3, 20, 49):
        a = ds.batch(np.array([t]))
        b = observation_batch(observation_at(demo, t, spec), layout, state_norm, low_norm, enc)
        torch.testing.assert_close(a["x0"], b["x0"], rtol=0, atol=1e-6)
        torch.testing.assert_close(a["low_dim"], b["low_dim"], rtol=0, atol=1e-6)
        for cam in ("front", "wrist"):
            assert torch.equal(a["images"][cam], b["images"][cam])


def test_dataset_file_windows_from_disk(tmp_path, sim_spec_dict, learn):
    spec = learn.tiny_spec(sim_spec_dict)
    path = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=2, length=30)
    with DatasetFile(path) as f:
        demo = f.load_demo("demo_1")
    obs = observation_at(demo, 29, f.spec)
    np.testing.assert_allclose(obs.state_history[-1], demo.state(f.state_keys())[29])
    with pytest.raises(IndexError, match="tick 30 outside"):
        observation_at(demo, 30, spec)


def test_normalizer_round_trip_and_floor():
    rng = np.random.default_rng(0)
    data = np.concatenate([rng.uniform(-3.0, 5.0, (500, 2)), np.zeros((500, 1))], axis=1)  # joint-like
    data[::100, 2] = 1.0  # a gripper that rarely moves
    cfg = NormalizerConfig(min_spread=1e-3, range_fraction=0.2)
    norm = Normalizer.fit(data, cfg, names=["a", "b", "grip"])
    x = rng.normal(size=(7, 16, 3))
    np.testing.assert_allclose(norm.unnormalize(norm.normalize(x)), x, rtol=0, atol=1e-12)
    t = torch.from_numpy(x)
    torch.testing.assert_close(norm.unnormalize(norm.normalize(t)), t)
    assert norm.spread[2] == pytest.approx(0.2)  # floored to 0.2 * range, not its std of ~0.1
    assert np.abs(norm.normalize(data)).max() <= 1 / 0.2 + 1e-9
    np.testing.assert_allclose(norm.normalize(data)[:, :2].std(0), 1.0, rtol=1e-9)
    again = Normalizer.from_dict(norm.to_dict())
    assert again == norm  # JSON keeps float64 exactly
    const = Normalizer.fit(np.ones((10, 2)), cfg)
    assert np.all(const.spread == 1e-3)
    with pytest.raises(ValueError, match="expects 3 features"):
        norm.normalize(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="NaN or Inf"):
        Normalizer.fit(np.array([[np.nan, 1.0]]))


def test_normalizer_keeps_the_data_range_and_the_policy_clamps_to_it():
    from tp_policy_node.policy.processing import chunk_positions, clamp_to_range

    rng = np.random.default_rng(1)
    data = rng.uniform([-1.5, 0.0], [0.5, 2.0], (400, 2))
    norm = Normalizer.fit(data, NormalizerConfig(), names=["j6", "grip"])
    np.testing.assert_array_equal(norm.low, data.min(0))
    np.testing.assert_array_equal(norm.high, data.max(0))
    again = Normalizer.from_dict(norm.to_dict())
    np.testing.assert_array_equal(again.low, norm.low) and np.testing.assert_array_equal(again.high, norm.high)
    # A chunk leaving the range by 1.0 in both directions is clamped to the range widened by 5 % of its width.
    width = norm.high - norm.low
    chunk = np.stack([norm.low - 1.0, norm.high + 1.0, (norm.low + norm.high) / 2])
    out = chunk_positions(torch.from_numpy(norm.normalize(chunk)), norm, 0.05)
    np.testing.assert_allclose(out[0], norm.low - 0.05 * width, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[1], norm.high + 0.05 * width, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[2], chunk[2], rtol=0, atol=1e-12)  # inside: untouched
    np.testing.assert_allclose(clamp_to_range(chunk, norm, None), chunk)  # off
    # A record written before the range was kept loads, and nothing is clamped.
    old = {k: v for k, v in norm.to_dict().items() if k not in ("low", "high")}
    np.testing.assert_allclose(clamp_to_range(chunk, Normalizer.from_dict(old), 0.05), chunk)
    with pytest.raises(ValueError, match="low/high"):
        Normalizer(norm.mean, norm.spread, low=norm.high + 1, high=norm.low)


def test_discrete_dimensions_keep_their_levels_and_chunks_snap_onto_them():
    from tp_policy_node.policy.processing import chunk_positions, snap_to_levels

    rng = np.random.default_rng(2)
    n = 300
    joints = rng.uniform(-1.0, 1.0, n)  # continuous: no levels
    grasp = rng.choice([-1.5, 0.0, 1.2], n)  # the hand's button: open / stop / close
    spread = np.zeros(n)  # never used: one level
    norm = Normalizer.fit(np.stack([joints, grasp, spread], axis=1), names=["j1", "grasp", "spread"])
    assert norm.levels == (None, (-1.5, 0.0, 1.2), (0.0,))
    again = Normalizer.from_dict(norm.to_dict())
    assert again.levels == norm.levels
    chunk = np.array([[0.3, 0.4, 0.2], [0.31, 0.7, -0.1], [-0.2, -1.0, 0.0], [0.0, 5.0, 0.0]])
    snapped = snap_to_levels(chunk, norm)
    np.testing.assert_array_equal(snapped[:, 0], chunk[:, 0])  # the joint is left alone
    np.testing.assert_array_equal(snapped[:, 1], [0.0, 1.2, -1.5, 1.2])  # nearest level (0.4 -> 0, 0.7 -> 1.2)
    np.testing.assert_array_equal(snapped[:, 2], 0.0)
    through = chunk_positions(torch.from_numpy(norm.normalize(chunk)), norm, None, snap=True)
    np.testing.assert_allclose(through, snapped, atol=1e-12)
    np.testing.assert_allclose(chunk_positions(torch.from_numpy(norm.normalize(chunk)), norm, None), chunk,
                               atol=1e-12)  # snap off
    # A record written before the levels were kept loads, and nothing is snapped.
    old = {k: v for k, v in norm.to_dict().items() if k != "levels"}
    np.testing.assert_array_equal(snap_to_levels(chunk, Normalizer.from_dict(old)), chunk)
    with pytest.raises(ValueError, match="levels"):
        Normalizer(norm.mean, norm.spread, levels=[None, None])
