"""The int8 export of a checkpoint: real calibration on a real HDF5 dataset, the accuracy gate, the weights hash,
the fp32 fallback, and the backends the policy parameter selects (a small model: the suite stays fast)."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest
import safetensors.torch

from tp_policy_node.checkpoint import POLICY_JSON, WEIGHTS_FILE
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.windows import observation_at
from tp_policy_node.policy.export import (
    BODY_INT8,
    EXPORT_DIR,
    EXPORT_JSON,
    ExportConfig,
    chunk_gate,
    encoder_file,
    graph_digest,
    read_export,
    weights_sha256,
)
from tp_policy_node.policy.policy import Policy, export_policy
from tp_policy_node.train.trainer import Trainer


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory, learn):
    """A small checkpoint (two cameras, low-dim) trained on a real dataset with a validation split."""
    import torch

    from tp_wam_bridge.cell_spec import builtin_spec_path
    from tp_wam_bridge.config_io import read_mapping

    root = tmp_path_factory.mktemp("export")
    spec = learn.tiny_spec(read_mapping(builtin_spec_path("cell_sim")), cameras=("front", "wrist"))
    path = learn.write_dataset(root / "data.hdf5", spec, demos=4, length=40)
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    Trainer(learn.tiny_config(path, "temporal", steps=30), root / "run").run()
    torch.set_num_threads(before)
    return root


@pytest.fixture()
def run(trained_run, tmp_path):
    """A private copy of the trained run whose checkpoint names the copied dataset."""
    root = tmp_path / "copy"
    shutil.copytree(trained_run, root)
    data = root / "data.hdf5"
    for meta_path in (root / "run").rglob(POLICY_JSON):
        meta = json.loads(meta_path.read_text())
        meta["dataset"]["path"] = str(data)
        meta_path.write_text(json.dumps(meta))
    return root / "run", data


def ckpt_of(run_dir):
    return Policy.from_checkpoint(run_dir).checkpoint_dir


SMALL = ExportConfig(calib_windows=16, gate_windows=24)


def test_export_writes_gated_graphs_with_the_weights_hash(run):
    run_dir, data = run
    record = export_policy(run_dir, config=SMALL)
    ckpt = ckpt_of(run_dir)
    folder = ckpt / EXPORT_DIR
    assert json.loads((folder / EXPORT_JSON).read_text()) == record
    assert record["weights_sha256"] == weights_sha256(ckpt / WEIGHTS_FILE)
    cal = record["calibration"]
    assert cal["path"] == str(data) and cal["gate_windows_from"] == "validation demos"
    assert not set(cal["calibration_demos"]) & set(cal["gate_demos"])  # gated on held-out demos
    assert cal["body_feeds"] == sum((1, 2, 4, 10))  # the body's inputs along the sampler at 1, 2, 4, 10 NFE
    gates = record["gate"]["candidates"]
    for gate in gates:
        assert set(gate["p95_by_nfe"]) == {"1", "10"} and len(gate["p95_by_nfe"]["1"]) == 9
        assert gate["passed"] == (gate["worst_p95"] <= 0.01)
    assert [g["passed"] for g in gates[:-1]] == [False] * (len(gates) - 1)  # stops at the first that passes
    int8 = record["int8"]
    assert int8["passed"] == gates[-1]["passed"]
    expected = set()
    if int8["passed"]:
        expected |= {BODY_INT8} if int8["parts"]["unet"] == "int8" else set()
        expected |= {encoder_file(c) for c in ("front", "wrist")} if int8["parts"]["encoders"] == "int8" else set()
    assert set(record["files"]) == expected
    for name in record["files"]:
        assert (folder / name).read_bytes()[:2] != b"\x80\x04"  # ONNX protobufs, never pickles
        assert graph_digest(folder / name) == record["weights_sha256"]  # each graph names its weights
    assert not list(ckpt.glob(".export.*"))  # no temporary folder left behind
    assert export_policy(run_dir, config=SMALL)["created_utc"] == record["created_utc"]  # current: not rebuilt


def test_int8_backend_runs_the_gated_graphs_and_auto_selects_them(run):
    run_dir, data = run
    # A bound the int8 U-Net and encoders of this barely trained net pass (the user's explicit, recorded choice).
    record = export_policy(run_dir, config=ExportConfig(calib_windows=16, gate_windows=24, gate_fraction=0.5),
                           force=True)
    assert record["int8"]["parts"] == {"unet": "int8", "encoders": "int8"} and record["gate"]["fraction"] == 0.5
    folder = ckpt_of(run_dir) / EXPORT_DIR
    assert {graph_digest(folder / n) for n in record["files"]} == {record["weights_sha256"]}
    eager = Policy.from_checkpoint(run_dir, backend="eager")
    int8 = Policy.from_checkpoint(run_dir, backend="int8")
    auto = Policy.from_checkpoint(run_dir, backend="auto")
    assert eager.backend == "eager" and int8.backend == "int8" and auto.backend == "int8"
    assert int8.precision == {"unet": "int8", "encoders": "int8"} and "gate passed" in int8.backend_reason
    with DatasetFile(data) as ds:
        demo = ds.load_demo(eager.meta["dataset"]["valid_demos"][0])
    errs = []
    for t in range(6, 30, 3):
        obs = observation_at(demo, t, eager.layout)
        errs.append(np.abs(eager.act(obs, nfe=10).positions - int8.act(obs, nfe=10).positions)
                    / eager.state_norm.spread)
    err = np.percentile(np.concatenate(errs), 95)
    # The node-facing step runs the quantized graphs (not fp32) and its error is the size the gate measured.
    assert 1e-4 < err < 3 * record["gate"]["candidates"][0]["worst_p95"]
    assert Policy.from_checkpoint(run_dir, backend="onnxruntime").backend == "onnx"  # the old name still works


def test_changed_weights_rebuild_the_export(run):
    run_dir, _ = run
    first = export_policy(run_dir, config=SMALL)
    ckpt = ckpt_of(run_dir)
    tensors = safetensors.torch.load_file(str(ckpt / WEIGHTS_FILE))
    name = next(k for k in tensors if k.endswith("final_proj.weight"))
    tensors[name] = tensors[name] * 1.01
    safetensors.torch.save_file(tensors, str(ckpt / WEIGHTS_FILE))
    record, why = read_export(ckpt, ckpt / WEIGHTS_FILE)
    assert record is None and "other weights" in why
    policy = Policy.from_checkpoint(run_dir, backend="int8")  # rebuilt at load
    second = json.loads((ckpt / EXPORT_DIR / EXPORT_JSON).read_text())
    assert second["weights_sha256"] == weights_sha256(ckpt / WEIGHTS_FILE) != first["weights_sha256"]
    assert policy.backend == ("int8" if second["int8"]["passed"] else "onnx")


def test_a_failed_gate_falls_back_to_fp32_with_a_logged_reason(run, caplog):
    run_dir, _ = run
    export_policy(run_dir, config=ExportConfig(calib_windows=16, gate_windows=24, gate_fraction=1e-9))  # none is exact
    with caplog.at_level(logging.WARNING):
        policy = Policy.from_checkpoint(run_dir, backend="int8")
    assert policy.backend == "onnx" and policy.precision == {"unet": "fp32", "encoders": "fp32"}
    assert "accuracy gate" in policy.backend_reason
    assert any("runs onnx (fp32)" in r.getMessage() and "accuracy gate" in r.getMessage() for r in caplog.records)
    record = json.loads((policy.checkpoint_dir / EXPORT_DIR / EXPORT_JSON).read_text())
    assert not record["int8"]["passed"] and record["files"] == []
    assert [g["candidate"] for g in record["gate"]["candidates"]] == [
        "int8 U-Net + int8 encoders", "int8 U-Net + fp32 encoders", "fp32 U-Net + int8 encoders"]


def test_no_calibration_data_means_fp32_with_the_reason(run, caplog):
    run_dir, data = run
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
    run_dir, _ = run
    with pytest.raises(ValueError, match="unknown policy backend 'fast'.*eager"):
        Policy.from_checkpoint(run_dir, backend="fast")
    assert encoder_file("front") == "encoder.front.int8.onnx"


def test_the_node_and_evaluate_take_the_backend_parameter():
    import importlib.util
    from pathlib import Path

    from tp_policy_node.evaluation.config import EvalConfig
    from tp_policy_node.policy.export import BACKENDS
    from tp_policy_node.serve.params import BACKENDS as NODE_BACKENDS
    from tp_policy_node.serve.params import PolicyNodeParams
    from tp_wam_bridge.config_io import ConfigError, from_dict
    from tp_wam_bridge.serve.params import params_from_values

    assert NODE_BACKENDS == BACKENDS
    assert params_from_values(PolicyNodeParams, {}).backend == "auto"
    assert params_from_values(PolicyNodeParams, {"backend": "int8"}).backend == "int8"
    with pytest.raises(ConfigError, match="backend"):
        params_from_values(PolicyNodeParams, {"backend": "fast"})
    assert EvalConfig().backend == "auto"
    with pytest.raises(ConfigError, match="backend"):
        from_dict(EvalConfig, {"backend": "fast"})
    tool = Path(__file__).resolve().parents[2] / "tools" / "evaluate.py"
    spec = importlib.util.spec_from_file_location("evaluate_tool", tool)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    args = module.parse_args(["--ckpt", "x", "--backend", "onnx"])
    assert module.build_config(args).backend == "onnx"
