"""The int8 export of a checkpoint: real calibration on a real HDF5 dataset, the accuracy gate, the weights hash,
the fp32 fallback, and the backends the policy parameter selects (a small model: the suite stays fast)."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import safetensors.torch

from tp_policy_node.checkpoint import WEIGHTS_FILE
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.windows import observation_at
from tp_policy_node.policy import export as export_mod
from tp_policy_node.policy.export import (
    BODY_INT8,
    EXPORT_DIR,
    EXPORT_JSON,
    chunk_gate,
    encoder_file,
    export_policy,
    weights_sha256,
)
from tp_policy_node.policy.policy import Policy
from tp_policy_node.train.trainer import Trainer


@pytest.fixture()
def run(tmp_path, learn, sim_spec_dict):
    """A trained small checkpoint (two cameras, low-dim) on a real dataset with a validation split."""
    spec = learn.tiny_spec(sim_spec_dict, cameras=("front", "wrist"))
    path = learn.write_dataset(tmp_path / "data.hdf5", spec, demos=4, length=40)
    config = learn.tiny_config(path, "temporal", steps=30)
    Trainer(config, tmp_path / "run").run()
    return tmp_path / "run", path, spec


def ckpt_of(run_dir):
    return Policy.from_checkpoint(run_dir).checkpoint_dir


def test_export_writes_gated_int8_graphs_with_the_weights_hash(run):
    run_dir, data, _ = run
    record = export_policy(run_dir)
    ckpt = ckpt_of(run_dir)
    folder = ckpt / EXPORT_DIR
    assert json.loads((folder / EXPORT_JSON).read_text()) == record
    assert record["weights_sha256"] == weights_sha256(ckpt / WEIGHTS_FILE)
    cal = record["calibration"]
    assert cal["path"] == str(data) and cal["gate_windows_from"] == "validation demos"
    assert not set(cal["calibration_demos"]) & set(cal["gate_demos"])  # gated on held-out demos
    assert cal["body_feeds"] == sum((1, 2, 4, 10))  # the body's inputs along the sampler at 1, 2, 4, 10 NFE
    first = record["gate"]["candidates"][0]
    assert set(first["p95_by_nfe"]) == {"1", "10"} and len(first["p95_by_nfe"]["1"]) == 9
    assert first["passed"] == (first["worst_p95"] <= 0.01)
    assert record["int8"]["passed"], record["gate"]
    assert BODY_INT8 in record["files"]
    for name in record["files"]:
        assert (folder / name).read_bytes()[:2] != b"\x80\x04"  # ONNX protobufs, never pickles
    assert not list(ckpt.glob(".export.*"))  # no temporary folder left behind


def test_int8_backend_matches_fp32_within_the_gate_and_auto_selects_it(run):
    run_dir, data, spec = run
    eager = Policy.from_checkpoint(run_dir, backend="eager")
    int8 = Policy.from_checkpoint(run_dir, backend="int8")
    auto = Policy.from_checkpoint(run_dir)  # default eager in the library; the tools' default is auto
    auto = Policy.from_checkpoint(run_dir, backend="auto")
    assert eager.backend == "eager" and int8.backend == "int8" and auto.backend == "int8"
    assert int8.precision["unet"] == "int8" and "gate passed" in int8.backend_reason
    with DatasetFile(data) as ds:
        demo = ds.load_demo(eager.meta["dataset"]["valid_demos"][0])
    errs = []
    for t in range(6, 30, 3):
        obs = observation_at(demo, t, eager.layout, stamp_s=t * 0.1)
        a = eager.act(obs, nfe=10).positions
        b = int8.act(obs, nfe=10).positions
        errs.append(np.abs(a - b) / eager.state_norm.spread)
    # Normalized error of whole steps through the node-facing API, same bound as the gate.
    assert np.percentile(np.concatenate(errs), 95) <= 0.01
    onnx = Policy.from_checkpoint(run_dir, backend="onnxruntime")  # the old name still works
    assert onnx.backend == "onnx"


def test_changed_weights_rebuild_the_export(run):
    run_dir, _, _ = run
    first = export_policy(run_dir)
    ckpt = ckpt_of(run_dir)
    tensors = safetensors.torch.load_file(str(ckpt / WEIGHTS_FILE))
    name = next(k for k in tensors if k.endswith("final_proj.weight"))
    tensors[name] = tensors[name] * 1.01
    safetensors.torch.save_file(tensors, str(ckpt / WEIGHTS_FILE))
    record, why = export_mod.read_export(ckpt, ckpt / WEIGHTS_FILE)
    assert record is None and "other weights" in why
    policy = Policy.from_checkpoint(run_dir, backend="int8")  # rebuilt at load
    second = json.loads((ckpt / EXPORT_DIR / EXPORT_JSON).read_text())
    assert second["weights_sha256"] == weights_sha256(ckpt / WEIGHTS_FILE) != first["weights_sha256"]
    assert policy.backend == "int8"


def test_a_failed_gate_falls_back_to_fp32_with_a_logged_reason(run, monkeypatch, caplog):
    run_dir, _, _ = run
    monkeypatch.setattr(export_mod, "GATE_FRACTION", 1e-9)  # no int8 graph is that exact
    with caplog.at_level(logging.WARNING):
        policy = Policy.from_checkpoint(run_dir, backend="int8")
    assert policy.backend == "onnx" and policy.precision == {"unet": "fp32", "encoders": "fp32"}
    assert "accuracy gate" in policy.backend_reason
    assert any("runs onnx (fp32)" in r.getMessage() and "accuracy gate" in r.getMessage() for r in caplog.records)
    record = json.loads((policy.checkpoint_dir / EXPORT_DIR / EXPORT_JSON).read_text())
    assert not record["int8"]["passed"] and record["files"] == []
    assert [g["candidate"] for g in record["gate"]["candidates"]] == ["int8 U-Net + int8 encoders",
                                                                      "int8 U-Net + fp32 encoders"]


def test_no_calibration_data_means_fp32_with_the_reason(run, caplog):
    run_dir, data, _ = run
    data.unlink()
    with caplog.at_level(logging.WARNING):
        policy = Policy.from_checkpoint(run_dir, backend="auto")
    assert policy.backend == "onnx" and "is not there" in policy.backend_reason
    assert str(data) in caplog.text


def test_gate_statistic():
    ref = {1: np.zeros((4, 16, 2)), 10: np.zeros((4, 16, 2))}
    cand = {1: np.zeros((4, 16, 2)), 10: np.zeros((4, 16, 2))}
    cand[10][..., 1] = 0.02  # one dimension off by 2 % of its spread everywhere
    out = chunk_gate(ref, cand)
    assert not out["passed"] and out["p95_by_nfe"]["10"] == [0.0, pytest.approx(0.02)]
    cand[10][0, 0, 1] = 0.02
    cand[10][..., 1] = 0.0
    cand[10][0, 0, 1] = 1.0  # one outlier in 64 values: above the 95th percentile
    assert chunk_gate(ref, cand)["passed"]


def test_unknown_backend_is_refused(run):
    run_dir, _, _ = run
    with pytest.raises(ValueError, match="unknown policy backend 'fast'.*eager"):
        Policy.from_checkpoint(run_dir, backend="fast")
    assert encoder_file("front") == "encoder.front.int8.onnx"
