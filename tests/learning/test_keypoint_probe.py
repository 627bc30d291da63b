"""The keypoint probe (metrics/keypoint_probe.py, tools/probe_keypoints.py): it reads the keypoints the policy reads,
it scores only demos it was not fitted on, and the tool aligns a camera dataset with its scene-state twin."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from tp_policy_node.data.dataset_file import DatasetFile, DatasetWriter
from tp_policy_node.metrics.keypoint_probe import (
    ProbeConfig,
    angle_error_rad,
    demo_folds,
    frame_keypoints,
    held_out_predictions,
    mean_predictions,
)
from tp_policy_node.models.obs_encoder import ObservationEncoder
from tp_policy_node.train.trainer import Trainer
from tp_wam_bridge.cell_spec import CellSpec

TOOLS = Path(__file__).resolve().parents[2] / "tools"


def test_the_probe_reads_the_keypoints_behind_the_policys_camera_features():
    encoder = ObservationEncoder(["front"], {"front": (24, 32)}, None, obs_window=1, low_dim=0, trunk="conv",
                                 num_keypoints=4, feature_dim=8).eval()
    frames = np.random.default_rng(0).integers(0, 255, (5, 24, 32, 3), dtype=np.uint8)
    keypoints = frame_keypoints(encoder, "front", frames, batch=2)
    assert keypoints.shape == (5, 8) and np.all(np.abs(keypoints) <= 1.0)
    with torch.inference_mode():
        features = encoder.camera_features({"front": torch.from_numpy(frames)[:, None]})["front"][:, 0]
        projected = encoder.image_encoders["front"].proj(torch.from_numpy(keypoints))
    np.testing.assert_allclose(projected.numpy(), features.numpy(), atol=1e-5)


def test_held_out_demos_are_predicted_from_what_generalizes_not_from_what_was_memorized():
    rng = np.random.default_rng(0)
    demos, ticks = 40, 20
    groups = np.repeat(np.arange(demos), ticks)
    signal = rng.uniform(-1, 1, (demos * ticks, 2))
    y_signal = np.sin(2 * signal[:, :1]) + signal[:, 1:] ** 2  # a nonlinear function of the features
    folds = demo_folds(groups, 4)
    assert sorted(np.concatenate(folds).tolist()) == list(range(demos))  # each demo held out exactly once
    config = ProbeConfig(hidden=(64, 64), steps=400)
    fitted = held_out_predictions(signal, y_signal, groups, folds, config)
    assert np.median(np.abs(fitted - y_signal)) < 0.1 * np.std(y_signal)
    # A per-demo target behind per-demo random features: memorizable in-sample, unknowable for a held-out demo.
    demo_code = rng.normal(size=(demos, 4))[groups]
    y_demo = rng.normal(size=(demos, 1))[groups]
    guessed = held_out_predictions(demo_code, y_demo, groups, folds, config)
    assert np.median(np.abs(guessed - y_demo)) > 0.4 * np.std(y_demo)
    reference = mean_predictions(y_demo, groups, folds)  # the uninformed row: the other folds' mean
    held = np.isin(groups, folds[0])
    np.testing.assert_allclose(reference[held], y_demo[~held].mean(), atol=1e-12)
    first = np.arange(len(groups)) % ticks == 0
    at_first = mean_predictions(y_demo, groups, folds, within=first)
    np.testing.assert_allclose(at_first[held], y_demo[~held & first].mean(), atol=1e-12)
    with pytest.raises(ValueError, match="folds"):
        demo_folds(groups, demos + 1)


def test_direction_errors_wrap_around_pi():
    pred = np.array([[np.cos(3.1), np.sin(3.1)], [1.0, 0.0]])
    true = np.array([[np.cos(-3.1), np.sin(-3.1)], [0.0, 2.0]])
    np.testing.assert_allclose(angle_error_rad(pred, true), [2 * np.pi - 6.2, np.pi / 2], atol=1e-9)


def _truth_twin(camera_path: Path, out: Path, sim_spec_dict: dict, shift_ticks: bool = False) -> Path:
    """The camera dataset's demos with the scene state in place of the cameras, as the privileged twin of the same
    bags would be: same names, same ticks; the mug and its handle differ per demo."""
    d = copy.deepcopy(sim_spec_dict)
    d["conditioning"]["cameras"] = []
    d["conditioning"]["low_dim"] = list(d["conditioning"]["low_dim"]) + [
        {"key": "scene_state", "source": "scene", "field": "position"}]
    spec = CellSpec.from_dict(d)
    names = list(spec.scene.joints)
    rng = np.random.default_rng(1)
    with DatasetFile(camera_path) as cams, DatasetWriter(out, spec) as w:
        for name in cams.demo_names:
            demo = cams.load_demo(name)
            n = len(demo)
            scene = np.zeros((n, len(names)))
            yaw = rng.uniform(-2.1, -1.05)
            scene[:, names.index("mug_x")] = rng.uniform(0.62, 0.72)
            scene[:, names.index("mug_y")] = rng.uniform(0.13, 0.23)
            scene[:, names.index("mug_handle_x")] = np.cos(yaw)
            scene[:, names.index("mug_handle_y")] = np.sin(yaw)
            obs = {k: v for k, v in demo.obs.items() if not k.endswith("_image")}
            obs["scene_state"] = scene
            ts = demo.timestamps_s + (0.05 if shift_ticks and name == cams.demo_names[-1] else 0.0)
            w.add_demo(obs, ts)
    return out


def test_the_probe_tool_tables_each_feature_set_and_refuses_a_twin_with_other_ticks(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict, cameras=("front", "wrist"))
    data = learn.write_dataset(tmp_path / "cams.hdf5", spec, demos=4, length=30)
    Trainer(learn.tiny_config(data, "temporal", steps=3), tmp_path / "run").run()
    truth = _truth_twin(data, tmp_path / "truth.hdf5", sim_spec_dict)
    env = {"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    args = [sys.executable, TOOLS / "probe_keypoints.py", "--ckpt", tmp_path / "run", "--data", data,
            "--folds", "2", "--steps", "20", "--threads", "1"]
    out = subprocess.run([*map(str, args), "--truth", str(truth), "--json", str(tmp_path / "p" / "probe.json")],
                         capture_output=True, text=True, timeout=180, env=env)
    assert out.returncode == 0, out.stderr
    rows = ("none (the other folds' mean)", "proprioception", "front", "wrist", "front + wrist",
            "proprioception + front", "proprioception + wrist", "proprioception + front + wrist")
    for row in rows:
        assert out.stdout.count(f"| {row} |") == 3, out.stdout  # one row per moment of the demo
    result = json.loads((tmp_path / "p" / "probe.json").read_text())
    labels = [t["label"] for t in result["targets"]]
    assert labels == ["mug (bottom centre)", "handle bar", "handle direction", "handle bar from tool"]  # varying
    assert list(result["sets"]) == list(rows)
    first = result["sets"]["proprioception + front + wrist"]["handle bar"]["first frame"]
    assert np.isfinite(first) and first > 0 and result["demos"] == 4 and result["ticks"] == 120
    shifted = _truth_twin(data, tmp_path / "shifted.hdf5", sim_spec_dict, shift_ticks=True)
    bad = subprocess.run([*map(str, args), "--truth", str(shifted)], capture_output=True, text=True, timeout=180,
                         env=env)
    assert bad.returncode == 2 and "demo 'demo_3' has other ticks" in bad.stderr, bad.stderr
