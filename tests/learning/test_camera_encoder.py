"""The camera pathway that learns on CPU cores (issue 29): the spec's region of interest, the shallow keypoint
encoder, per-camera input sizes, the random shift, and observations with cameras the policy does not read."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.observation import Observation
from tp_policy_node.data.resampler import resize_to_policy
from tp_policy_node.models.conv_keypoints import ConvKeypointEncoder
from tp_policy_node.models.obs_encoder import ObservationEncoder
from tp_policy_node.policy.config import CameraEncoderConfig, EncoderConfig, preset
from tp_policy_node.policy.processing import check_observation, encoder_crop_size, encoder_image_size
from tp_wam_bridge.cell_spec import CellSpec
from tp_wam_bridge.config_io import ConfigError


def test_the_front_view_is_cut_to_its_region_of_interest_before_the_resize(sim_spec):
    front = sim_spec.camera("front")
    x, y, w, h = front.policy_roi
    frame = np.zeros((front.height, front.width, 3), np.uint8)
    frame[y : y + h, x : x + w] = 200  # the region bright, everything outside it dark
    out = resize_to_policy(frame, front)
    assert out.shape == (front.policy_height, front.policy_width, 3)
    assert np.all(out == 200)  # nothing from outside the region reached the policy's frame
    half = resize_to_policy(frame[::2, ::2], front)  # a stream at half the native size: the same region
    assert np.all(half == 200)


def test_a_region_outside_the_frame_is_refused_and_a_changed_region_is_a_spec_mismatch(sim_spec_dict, sim_spec):
    sim_spec_dict["cameras"][0]["policy_roi"] = [200, 0, 200, 100]
    with pytest.raises(ConfigError, match="policy_roi.*inside the 320x240 frame"):
        CellSpec.from_dict(sim_spec_dict)
    sim_spec_dict["cameras"][0]["policy_roi"] = [0, 0, 320, 240]
    other = CellSpec.from_dict(sim_spec_dict)
    assert any("region of interest" in p for p in sim_spec.mismatch(other))


def test_the_keypoint_encoder_keeps_a_large_map_where_the_resnet_ends_at_2x2():
    enc = ConvKeypointEncoder((16, 32, 32), (2, 2, 1), num_keypoints=8, out_dim=16)
    x = torch.rand(3, 3, 72, 108)
    assert enc.trunk(x).shape[-2:] == (18, 27)
    assert enc(x).shape == (3, 16)


def test_the_keypoint_encoder_learns_where_a_small_object_is():
    """A 3x3 pixel square anywhere in a 48x64 frame: a few hundred steps put its position within ~1.5 pixels,
    what the mug (7 px wide in the front view's policy frame) needs to be found to the task's tolerance."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    enc = ConvKeypointEncoder((8, 16), (2, 1), num_keypoints=16, out_dim=2)
    opt = torch.optim.Adam(enc.parameters(), lr=3e-3)

    def batch(n):
        ys = torch.randint(2, 46, (n,), generator=gen)
        xs = torch.randint(2, 62, (n,), generator=gen)
        img = torch.full((n, 3, 48, 64), 0.3)
        for i in range(n):
            img[i, 0, ys[i] - 1 : ys[i] + 2, xs[i] - 1 : xs[i] + 2] = 1.0
        return img, torch.stack([xs / 63.0, ys / 47.0], -1) * 2 - 1

    for _ in range(400):
        img, target = batch(32)
        loss = torch.nn.functional.mse_loss(enc(img), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    img, target = batch(64)
    with torch.no_grad():
        err_px = ((enc(img) - target).abs() / 2 * torch.tensor([63.0, 47.0])).max(-1).values
    assert float(err_px.median()) < 1.5, err_px


def test_each_camera_gets_its_own_size_and_an_unknown_camera_name_is_refused(sim_spec):
    layout = DataLayout.from_spec(sim_spec)
    enc = EncoderConfig(resize=(40, 40), crop=(36, 36), cameras={"wrist": CameraEncoderConfig(resize=(24, 32))})
    assert encoder_image_size(layout, enc) == {"front": (40, 40), "wrist": (24, 32)}
    assert encoder_crop_size(layout, enc) == {"front": (36, 36), "wrist": None}
    # the cpu preset: every camera as stored (front 72x108 of its region, wrist 48x64)
    cpu = preset("cpu").encoder
    assert encoder_image_size(layout, cpu) == {"front": (72, 108), "wrist": (48, 64)}
    with pytest.raises(ValueError, match=r"\['wirst'\].*\['front', 'wrist'\]"):
        encoder_image_size(layout, dataclasses.replace(enc, cameras={"wirst": CameraEncoderConfig()}))


def test_the_random_shift_moves_training_frames_and_leaves_inference_frames_whole():
    enc = ObservationEncoder(["front"], {"front": (12, 16)}, None, obs_window=2, low_dim=0, trunk="conv",
                             conv_channels=(4,), conv_strides=(1,), num_keypoints=2, feature_dim=4, shift_px=2)
    frames = torch.arange(12 * 16, dtype=torch.uint8).reshape(1, 1, 12, 16, 1).expand(1, 2, 12, 16, 3).contiguous()
    whole = enc.prepare_frames("front", frames)
    assert whole.shape == (2, 3, 12, 16) and torch.equal(whole[0, 0], frames[0, 0, :, :, 0].float() / 255)
    assert enc.crop_range("front") == (4, 4)
    centred = enc.prepare_frames("front", frames, torch.tensor([[2, 2]]))
    assert torch.equal(centred, whole)  # offset (2, 2) of the padded frame is the frame itself
    shifted = enc.prepare_frames("front", frames, torch.tensor([[0, 4]]))
    assert shifted.shape == whole.shape
    # two rows down (edge rows repeated at the top), two columns left
    assert torch.equal(shifted[0, 0, 2:, :-2], whole[0, 0, :-2, 2:])
    assert torch.equal(shifted[0, 0, 0], shifted[0, 0, 2])
    # with a crop too: the crop's offsets range over the padded frame, inference takes the unpadded centre
    cropped = ObservationEncoder(["front"], {"front": (12, 16)}, (8, 8), obs_window=2, low_dim=0, trunk="conv",
                                 conv_channels=(4,), conv_strides=(1,), num_keypoints=2, feature_dim=4, shift_px=2)
    assert cropped.crop_range("front") == (8, 12)
    centre = cropped.prepare_frames("front", frames)
    assert torch.equal(cropped.prepare_frames("front", frames, torch.tensor([[4, 6]])), centre)


def test_camera_dropout_zeroes_whole_views_in_training_only():
    enc = ObservationEncoder(["front", "wrist"], {"front": (12, 16), "wrist": (8, 8)}, None, obs_window=2, low_dim=3,
                             trunk="conv", conv_channels=(4,), conv_strides=(1,), num_keypoints=2, feature_dim=4,
                             camera_dropout=0.5)
    b = 400
    feats = {"front": torch.ones(b, 2, 4), "wrist": torch.full((b, 2, 4), 2.0)}
    low = torch.full((b, 2, 3), 3.0)
    enc.train()
    torch.manual_seed(0)
    cond = enc.assemble(feats, low, None).reshape(b, 2, 11)
    front, wrist = cond[..., :4], cond[..., 4:8]
    for view, value in ((front, 1.0), (wrist, 2.0)):
        zeroed = (view == 0).all(dim=(1, 2))
        kept = (view == value).all(dim=(1, 2))
        assert bool((zeroed | kept).all())  # a view is dropped whole (both frames, every feature) or kept as is
        assert 0.4 < float(zeroed.float().mean()) < 0.6
    assert not torch.equal((front == 0).all(dim=(1, 2)), (wrist == 0).all(dim=(1, 2)))  # independently per camera
    assert bool((cond[..., 8:] == 3.0).all())  # the low-dim features are never dropped
    enc.eval()
    assert torch.equal(enc.assemble(feats, low, None).reshape(b, 2, 11)[..., :8],
                       torch.cat([feats["front"], feats["wrist"]], dim=-1))
    with pytest.raises(ConfigError, match="camera_dropout"):
        EncoderConfig(camera_dropout=1.0).validate()


def test_an_observation_with_a_camera_the_policy_does_not_read_is_refused(sim_spec):
    layout = DataLayout.from_spec(sim_spec)
    w = layout.windows
    images = {c.name: np.zeros((w.obs_window, c.height, c.width, 3), np.uint8) for c in layout.cameras}
    obs = Observation(stamp_s=1.0, state_history=np.zeros((w.horizon, layout.state_dim)),
                      low_dim=np.zeros((w.obs_window, layout.low_dim_dim)), images=images)
    check_observation(obs, layout)
    misspelled = dataclasses.replace(obs, images={**images, "frnot": images["front"]})
    with pytest.raises(ValueError, match=r"cameras \['frnot'\] are not the policy's"):
        check_observation(misspelled, layout)
