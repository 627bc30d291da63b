"""The policy object and its checkpoints: round trip, refusals, observation checks, the per-step contract."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from tp_policy_node.checkpoint import POLICY_JSON, WEIGHTS_FILE, CheckpointError, resolve_checkpoint_dir
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.observation import Observation
from tp_policy_node.data.windows import observation_at
from tp_policy_node.policy.policy import Policy
from tp_policy_node.policy.processing import observation_batch
from tp_policy_node.train.trainer import Trainer


def train(tmp_path, learn, spec_dict, method="temporal", cameras=("front",), low_dim=True, steps=3, name="run"):
    spec = learn.tiny_spec(spec_dict, cameras=cameras, low_dim=low_dim)
    path = learn.write_dataset(tmp_path / f"{name}.hdf5", spec, demos=3, length=30)
    trainer = Trainer(learn.tiny_config(path, method, steps=steps), tmp_path / name)
    trainer.run()
    with DatasetFile(path) as ds:
        demo = ds.load_demo("demo_0")
    return trainer, spec, demo


@pytest.fixture()
def trained(tmp_path, learn, sim_spec_dict):
    return train(tmp_path, learn, sim_spec_dict, cameras=("front", "wrist"))


def test_checkpoint_round_trip_is_bit_identical(tmp_path, trained):
    trainer, spec, demo = trained
    policy = Policy.from_checkpoint(tmp_path / "run")
    assert policy.spec == spec and policy.method == "temporal"
    # The loaded weights are the trainer's EMA weights, exactly.
    ema = trainer.ema.model.state_dict()
    loaded = policy.model.state_dict()
    assert ema.keys() == loaded.keys() and all(torch.equal(ema[k], loaded[k]) for k in ema)
    # Same chunk as the in-memory model, and as a second load.
    obs = observation_at(demo, 12, spec)
    in_memory = Policy(trainer.ema.model, trainer.state_norm, trainer.low_norm, spec=spec)
    again = Policy.from_checkpoint(resolve_checkpoint_dir(tmp_path / "run") / WEIGHTS_FILE)
    for p in (in_memory, again):
        np.testing.assert_array_equal(policy.act(obs).positions, p.act(obs).positions)
    # Stochastic samplers are reproducible given a generator seed.
    a = policy.act(obs, sampler="sde", noise_scale=1.0, generator=7).positions
    b = again.act(obs, sampler="sde", noise_scale=1.0, generator=7).positions
    np.testing.assert_array_equal(a, b)
    meta = json.loads((resolve_checkpoint_dir(tmp_path / "run") / POLICY_JSON).read_text())
    assert meta["versions"]["torch"] == torch.__version__ and meta["normalizers"]["state"]["names"][0] == "wam_j1"
    assert meta["dataset"]["valid_demos"] and meta["parameter_counts"]["total"] > 0


def test_pickles_are_refused_with_a_clear_error(tmp_path, trained):
    trainer, _, _ = trained
    pt = tmp_path / "model.pt"
    torch.save(trainer.model.state_dict(), pt)  # the test writes a pickle; the library must never read one
    with pytest.raises(CheckpointError, match=r"model\.pt: refused.*never unpickles"):
        Policy.from_checkpoint(pt)
    folder = tmp_path / "pickled"
    folder.mkdir()
    shutil.copy(pt, folder / "policy_weights")
    with pytest.raises(CheckpointError, match=r"policy_weights: refused.*pickle protocol header|torch.save zip"):
        Policy.from_checkpoint(folder)
    # A pickle disguised as the weights file of a real checkpoint directory.
    ckpt = tmp_path / "disguised"
    shutil.copytree(resolve_checkpoint_dir(tmp_path / "run"), ckpt)
    shutil.copy(pt, ckpt / WEIGHTS_FILE)
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        Policy.from_checkpoint(ckpt)
    with pytest.raises(CheckpointError, match="does not exist"):
        Policy.from_checkpoint(tmp_path / "nothing_here")


def test_mismatching_spec_or_dimensions_are_refused_naming_the_mismatch(tmp_path, trained, learn, sim_spec_dict):
    other_size = learn.tiny_spec(sim_spec_dict, cameras=("front", "wrist"), size=24)
    with pytest.raises(CheckpointError, match="camera front policy size 16x16 != 24x24"):
        Policy.from_checkpoint(tmp_path / "run", expected_spec=other_size)
    one_cam = learn.tiny_spec(sim_spec_dict, cameras=("front",))
    with pytest.raises(CheckpointError, match=r"cameras \['front', 'wrist'\] != \['front'\]"):
        Policy.from_checkpoint(tmp_path / "run", expected_spec=one_cam)
    d = dict(sim_spec_dict)
    d["state"] = d["state"][:1]
    fewer = learn.tiny_spec(d, cameras=("front", "wrist"))
    with pytest.raises(CheckpointError, match="state columns"):
        Policy.from_checkpoint(tmp_path / "run", expected_spec=fewer)
    # Weights that do not fit the recorded config are named too.
    ckpt = tmp_path / "edited"
    shutil.copytree(resolve_checkpoint_dir(tmp_path / "run"), ckpt)
    meta = json.loads((ckpt / POLICY_JSON).read_text())
    meta["policy_config"]["unet"]["down_dims"] = [16, 48]
    (ckpt / POLICY_JSON).write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="weights do not fit the model: shape mismatch"):
        Policy.from_checkpoint(ckpt)


def test_bad_observations_are_refused(trained, tmp_path):
    _, spec, demo = trained
    policy = Policy.from_checkpoint(tmp_path / "run")
    good = observation_at(demo, 5, spec)
    nan_state = good.state_history.copy()
    nan_state[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"state_history is not finite in rows \[3\]"):
        policy.act(Observation(good.stamp_s, nan_state, good.low_dim, good.images))
    inf_low = good.low_dim.copy()
    inf_low[1, 0] = np.inf
    with pytest.raises(ValueError, match=r"low_dim is not finite in rows \[1\]"):
        policy.act(Observation(good.stamp_s, good.state_history, inf_low, good.images))
    with pytest.raises(ValueError, match=r"state_history has shape \(16, 8\).*\(16, 9\)"):
        policy.act(Observation(good.stamp_s, good.state_history[:, :8], good.low_dim, good.images))
    with pytest.raises(ValueError, match="camera 'wrist' is missing"):
        policy.act(Observation(good.stamp_s, good.state_history, good.low_dim, {"front": good.images["front"]}))
    small = {k: v[:, :8] for k, v in good.images.items()}
    with pytest.raises(ValueError, match=r"camera 'front' images are \(2, 8, 16, 3\)"):
        policy.act(Observation(good.stamp_s, good.state_history, good.low_dim, small))
    assert policy.latency_summary()["count"] == 0  # nothing was run


def test_one_step_runs_the_encoder_once_and_yields_a_chunk(trained, tmp_path):
    _, spec, demo = trained
    policy = Policy.from_checkpoint(tmp_path / "run")
    frames = {"front": [], "wrist": [], "body": 0}
    for cam, enc in policy.model.encoder.image_encoders.items():
        enc.register_forward_hook(lambda mod, args, out, cam=cam: frames[cam].append(args[0].shape[0]))
    body = policy.model.net.forward_with_film

    def counted(*args, **kwargs):
        frames["body"] += 1
        return body(*args, **kwargs)

    policy.model.net.forward_with_film = counted
    obs = observation_at(demo, 20, spec)
    out = policy.act(obs, nfe=10)
    # One encoder pass per camera for the whole step (both frames of the window), 10 network evaluations.
    assert frames == {"front": [2], "wrist": [2], "body": 10} and out.nfe == 10
    # At the next tick only the new frame is encoded: the older one is the previous tick's newest frame.
    policy.act(observation_at(demo, 21, spec), nfe=10)
    assert frames["front"] == [2, 1] and frames["wrist"] == [2, 1]
    assert out.positions.shape == (16, 9) and out.positions.dtype == np.float64
    assert 0 < out.encode_s < out.latency_s
    chunk = policy.to_chunk(obs, out, sequence=41)
    assert chunk.stamp_s == obs.stamp_s and chunk.first_future_index == 2 and chunk.execute_steps == 8
    assert chunk.joint_names == spec.state_names and chunk.sequence == 41
    assert chunk.step_period_s == pytest.approx(0.1) and chunk.inference_latency_s == out.latency_s
    np.testing.assert_allclose(chunk.row_times_s()[2], obs.stamp_s + 0.1)  # x1[o] is s[t+1]
    assert policy.execution_rows() == slice(2, 10)
    policy.act(obs, nfe=2, sampler="heun")
    summary = policy.latency_summary()
    assert summary["count"] == 3 and summary["median_ms"] > 0


def test_accelerated_paths_match_the_plain_policy(trained, tmp_path):
    _, spec, demo = trained
    plain = Policy.from_checkpoint(tmp_path / "run", frame_cache=False)
    cached = Policy.from_checkpoint(tmp_path / "run")
    ort = Policy.from_checkpoint(tmp_path / "run", backend="onnxruntime")
    for t in range(10, 14):
        obs = observation_at(demo, t, spec)
        ref = plain.act(obs).positions
        # Same pixels -> same features (up to the convolution's rounding at another batch size).
        np.testing.assert_allclose(cached.act(obs).positions, ref, rtol=0, atol=1e-6)
        np.testing.assert_allclose(ort.act(obs).positions, ref, rtol=0, atol=1e-4)
    assert cached.frame_cache.hits == 3 * 2  # ticks 11..13 reuse one frame per camera


def test_hoisted_field_equals_the_plain_forward(trained, tmp_path):
    _, spec, demo = trained
    policy = Policy.from_checkpoint(tmp_path / "run")
    model = policy.model
    batch = observation_batch(observation_at(demo, 9, spec), policy.layout, policy.state_norm,
                              policy.low_dim_norm, policy.config.encoder)
    with torch.no_grad():
        x0 = model.source(batch)
        cond = model.encode(batch)
        fast, plain = model.make_field(x0, cond, {}), model.plain_field(x0, cond)
        x = torch.randn_like(x0)
        for lam in (0.0, 0.3, 1.0):
            torch.testing.assert_close(fast(x, lam), plain(x, lam), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("method,cameras,low_dim", [("temporal", (), False), ("cfm", ("front",), True),
                                                    ("ddpm", (), True)])
def test_any_camera_count_and_state_only(tmp_path, learn, sim_spec_dict, method, cameras, low_dim):
    _, spec, demo = train(tmp_path, learn, sim_spec_dict, method=method, cameras=cameras, low_dim=low_dim)
    policy = Policy.from_checkpoint(tmp_path / "run")
    obs = observation_at(demo, 15, spec)
    assert set(obs.images) == set(cameras) and obs.low_dim.shape[1] == (4 + 9 if low_dim else 0)  # hand + tool pose
    nfe = 4 if method != "ddpm" else 5
    sampler = None if method != "ddpm" else "ddim"
    out = policy.act(obs, nfe=nfe, sampler=sampler, generator=0, return_trajectory=True)
    assert out.positions.shape == (16, 9) and len(out.trajectory) == nfe + 1
    assert np.all(np.isfinite(out.positions))


def test_a_safetensors_header_is_never_mistaken_for_a_pickle(tmp_path):
    """The first byte of a safetensors file is its header length: 0x80 must not read as a pickle opcode."""
    import safetensors.torch

    from tp_policy_node.checkpoint import _pickle_reason

    for n in range(40):
        path = tmp_path / f"w{n}.safetensors"
        safetensors.torch.save_file({"x" * n: torch.zeros(n + 1)}, str(path))
        assert _pickle_reason(path) is None
        plain = tmp_path / f"w{n}.weights"
        path.rename(plain)
        assert _pickle_reason(plain) is None
    pickled = tmp_path / "p.weights"
    torch.save({"a": torch.zeros(2)}, pickled, _use_new_zipfile_serialization=False)
    assert "pickle protocol header" in _pickle_reason(pickled)
    torch.save({"a": torch.zeros(2)}, tmp_path / "z.weights")
    assert "zip archive" in _pickle_reason(tmp_path / "z.weights")


def test_a_fresh_run_refuses_a_directory_with_checkpoints(trained, tmp_path, learn):
    trainer, _, _ = trained
    with pytest.raises(ValueError, match="already holds checkpoints.*resume"):
        Trainer(trainer.config, tmp_path / "run")
