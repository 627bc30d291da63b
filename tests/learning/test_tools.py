"""The command-line tools: train.py --help, offline_eval.py JSON output and its refusal of mismatching data."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from tp_policy_node.train.trainer import Trainer

TOOLS = Path(__file__).resolve().parents[2] / "tools"


def run_tool(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=120,
                          env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})


def test_train_help_names_the_options():
    out = run_tool(TOOLS / "train.py", "--help")
    assert out.returncode == 0
    for flag in ("--data", "--preset", "--method", "--resume", "--set", "torchrun"):
        assert flag in out.stdout


def test_train_set_reads_exponent_numbers_and_nested_config_errors(tmp_path):
    out = run_tool(TOOLS / "train.py", "--out", tmp_path / "r", "--data", tmp_path / "d.hdf5", "--print-config",
                   "--set", "optim.lr=3e-4", "--set", "distill.teacher=some/run")
    assert out.returncode == 0, out.stderr
    assert "lr: 0.0003" in out.stdout and "teacher: some/run" in out.stdout
    (tmp_path / "t.yaml").write_text("optim: {lr: 1e-3, weight_decay: 2.5E-6}\nsteps: 40\n")  # YAML files too
    out = run_tool(TOOLS / "train.py", "--out", tmp_path / "r", "--data", tmp_path / "d.hdf5", "--print-config",
                   "--config", tmp_path / "t.yaml")
    assert out.returncode == 0, out.stderr
    assert "lr: 0.001" in out.stdout and "weight_decay: 2.5e-06" in out.stdout and "steps: 40" in out.stdout
    bad = run_tool(TOOLS / "train.py", "--out", tmp_path / "r", "--data", tmp_path / "d.hdf5", "--print-config",
                   "--set", "distill.teacher=some/run", "--set", "distill.teacher_nfe=1")
    assert bad.returncode == 2 and "distill.teacher_nfe: must be >= 2" in bad.stderr


def test_offline_eval_prints_metrics_and_refuses_other_data(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict)
    data = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=3, length=30)
    Trainer(learn.tiny_config(data, "temporal", steps=3), tmp_path / "run").run()
    out = run_tool(TOOLS / "offline_eval.py", "--ckpt", tmp_path / "run", "--data", data, "--max-ticks", "3",
                   "--nfe", "2")
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["offline"]["ticks"] == 3 and result["offline"]["nfe"] == 2
    assert set(result["offline"]["executed_rmse_per_dim"]) == set(spec.state_names)
    coupling = result["static_coupling"]
    assert coupling["independent_gaussian_2HD"] == 2 * 16 * 9 and coupling["temporal"] > 0
    assert result["offline"]["straightness_joint_normalized"]["mean"] >= 1.0
    assert "transport_ee" in result["offline"]  # the WAM follower's forward kinematics were used
    rows = result["offline"]["ee_error_m_per_row"]
    assert set(rows) == {"policy", "hold", "constant_velocity"} and all(len(v) == 16 for v in rows.values())
    assert rows["hold"][0] == rows["hold"][1] == 0.0  # the overlap rows are known states
    other = learn.write_dataset(tmp_path / "o.hdf5", learn.tiny_spec(sim_spec_dict, size=20), demos=2, length=30)
    bad = run_tool(TOOLS / "offline_eval.py", "--ckpt", tmp_path / "run", "--data", other)
    assert bad.returncode == 2
    assert "does not fit checkpoint" in bad.stderr and "cameras (name, h, w)" in bad.stderr


def test_offline_eval_swaps_an_observation_between_demos_and_refuses_one_the_policy_does_not_read(tmp_path, learn,
                                                                                                   sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict)
    data = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=4, length=30)
    Trainer(learn.tiny_config(data, "temporal", steps=3), tmp_path / "run").run()
    common = [TOOLS / "offline_eval.py", "--ckpt", tmp_path / "run", "--data", data, "--split", "all", "--nfe", "2",
              "--no-fk"]
    own, swapped = (run_tool(*common, *extra) for extra in ([], ["--swap", "front_image"]))
    assert own.returncode == 0 and swapped.returncode == 0, own.stderr + swapped.stderr
    own, swapped = json.loads(own.stdout), json.loads(swapped.stdout)
    assert own["swapped"] == [] and swapped["swapped"] == ["front_image"]
    assert own["offline"]["ticks"] == swapped["offline"]["ticks"]
    # another scene's images reach the policy: its chunks, and so its error, change
    assert swapped["offline"]["executed_rmse"] != own["offline"]["executed_rmse"]
    bad = run_tool(*common, "--swap", "follower_joint_pos")
    assert bad.returncode == 2 and "--swap 'follower_joint_pos': not an observation the policy reads" in bad.stderr


def test_model_free_references_are_exact_for_uniform_motion():
    """Row i of a chunk is s_t + (i - o + 1) steps: extrapolating a uniform motion at its last velocity is the
    truth itself, holding the newest state falls behind by one step per row."""
    from tp_policy_node.data.windows import source_indices, target_indices
    from tp_policy_node.metrics.offline import _ee_positions, _references
    from tp_wam_bridge.cell_spec import WindowSpec
    from tp_wam_bridge.model.wam import follower_model

    w = WindowSpec()
    s = 0.2 + np.arange(60)[:, None] * np.array([0.01, -0.005, 0.004, 0.006, 0.0, 0.003, 0.002, 0.0, 0.0])
    t = 30
    history, truth = s[source_indices(t, 60, w)], s[target_indices(t, 60, w)]
    refs = _references(truth + 0.05, history, w.overlap)
    np.testing.assert_allclose(refs["constant_velocity"], truth, atol=1e-12)
    np.testing.assert_allclose(refs["hold"][: w.overlap], truth[: w.overlap])
    fk = follower_model().fk
    truth_p = _ee_positions(truth, fk, range(7))
    hold = np.linalg.norm(_ee_positions(refs["hold"], fk, range(7)) - truth_p, axis=1)
    assert hold[1] == 0.0 and np.all(np.diff(hold[1:]) > 0)
    assert np.linalg.norm(_ee_positions(refs["constant_velocity"], fk, range(7)) - truth_p, axis=1).max() < 1e-9


def test_bench_policy_times_a_trained_checkpoint_on_its_own_cell(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict, cameras=("front", "wrist"))
    data = learn.write_dataset(tmp_path / "d.hdf5", spec, demos=3, length=30)
    Trainer(learn.tiny_config(data, "temporal", steps=3), tmp_path / "run").run()
    out = run_tool(TOOLS / "bench_policy.py", "--ckpt", tmp_path / "run", "--threads", "1", "--reps", "2",
                   "--warmup", "1")
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    head = next(line for line in lines if line.startswith("Policy step, checkpoint"))
    # the checkpoint's own camera layout, not the cell_sim preset's, and the backend `auto` selected
    assert "front 16x16, wrist 16x16" in head and "auto chose " in head
    rows = [line for line in lines if line.startswith("| ") and line.split("|")[1].strip().isdigit()]
    assert [int(r.split("|")[1]) for r in rows] == [1, 2, 4, 10]
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")[1:]]
        assert len(cells) == 3 and all(float(c.split(" / ")[0]) > 0 for c in cells)
    assert any(line.startswith("- 1 thread: auto, temporal at 10 NFE ") for line in lines)
    bad = run_tool(TOOLS / "bench_policy.py", "--ckpt", tmp_path / "nothing", "--threads", "1")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert f"bench_policy.py: {tmp_path / 'nothing'}: checkpoint does not exist" in bad.stderr
