"""The spec a launch of the simulated cell runs a checkpoint on without `spec:=` (serve/checkpoint_spec.py): the
checkpoint's own when it is a simulated cell's (a built-in by name, else a YAML of it), cell_sim for a real cell's;
the lockstep evaluation without --spec uses the same rule."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from tp_policy_node.checkpoint import read_policy_meta, resolve_checkpoint_dir
from tp_policy_node.evaluation.runner import checkpoint_sim_spec
from tp_policy_node.serve.checkpoint_spec import checkpoint_spec_argument, spec_argument
from tp_wam_bridge.cell_spec import load_cell_spec

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def held_ckpt(tmp_path_factory, tiny_checkpoint_writer):
    return tiny_checkpoint_writer(tmp_path_factory.mktemp("held") / "run", load_cell_spec("cell_sim_jpeg_held"))


def test_a_checkpoint_of_a_built_in_simulated_spec_runs_on_that_spec_by_name(held_ckpt, tmp_path):
    assert checkpoint_spec_argument(held_ckpt, tmp_path) == "cell_sim_jpeg_held"
    assert checkpoint_sim_spec(read_policy_meta(resolve_checkpoint_dir(held_ckpt))) == load_cell_spec(
        "cell_sim_jpeg_held")
    assert list(tmp_path.iterdir()) == []  # nothing written for a built-in


def test_a_spec_of_its_own_is_written_once_as_yaml_and_a_real_cells_runs_on_cell_sim(tmp_path,
                                                                                     tiny_checkpoint_writer):
    own = dataclasses.replace(load_cell_spec("cell_sim_jpeg_held"), policy_rate_hz=5.0)
    first = spec_argument(own, tmp_path / "specs")
    assert Path(first).parent == tmp_path / "specs" and load_cell_spec(first) == own
    assert spec_argument(own, tmp_path / "specs") == first and len(list((tmp_path / "specs").iterdir())) == 1
    real = tiny_checkpoint_writer(tmp_path / "real", load_cell_spec("cell_real"))
    assert checkpoint_spec_argument(real, tmp_path / "x") == "cell_sim"  # the real cell has no scene stream


def test_the_tool_prints_the_spec_and_names_a_bad_checkpoint(held_ckpt, tmp_path):
    tool = [sys.executable, "-m", "tp_policy_node.serve.checkpoint_spec"]
    ok = subprocess.run([*tool, str(held_ckpt), "--out-dir", str(tmp_path)], capture_output=True, text=True,
                        cwd=ROOT, timeout=120)
    assert ok.returncode == 0 and ok.stdout.strip() == "cell_sim_jpeg_held", ok.stderr
    bad = subprocess.run([*tool, str(tmp_path / "nowhere")], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert bad.returncode == 2 and "nowhere" in bad.stderr and "does not exist" in bad.stderr
    assert "Traceback" not in bad.stderr
