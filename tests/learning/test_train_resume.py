"""tools/train.py --resume into a run without a checkpoint is refused; --resume-or-start says it starts fresh."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.train.trainer import Trainer
from tp_wam_bridge.config_io import to_dict

TRAIN = Path(__file__).resolve().parents[2] / "tools" / "train.py"


def _train(*args):
    return subprocess.run([sys.executable, str(TRAIN), *map(str, args)], capture_output=True, text=True, timeout=300,
                          env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})


def test_resume_without_a_checkpoint_is_refused_unless_resume_or_start(tmp_path, learn, sim_spec_dict):
    data = learn.write_dataset(tmp_path / "d.hdf5", learn.tiny_spec(sim_spec_dict), demos=3, length=30)
    cfg = learn.tiny_config(data, "temporal", steps=2)
    with pytest.raises(CheckpointError, match="nothing to resume: no checkpoint under"):
        Trainer(cfg, tmp_path / "lib_run", resume=True)
    config = tmp_path / "train.yaml"
    config.write_text(yaml.safe_dump(to_dict(cfg)))
    run = tmp_path / "run"
    refused = _train("--config", config, "--out", run, "--resume", "--no-progress")
    assert refused.returncode == 2
    assert "nothing to resume" in refused.stderr and "--resume-or-start" in refused.stderr
    assert not (run / "checkpoints").exists()
    started = _train("--config", config, "--out", run, "--resume-or-start", "--no-progress")
    assert started.returncode == 0, started.stderr
    assert f"no checkpoint in {run} to resume: starting at step 0" in started.stdout
    assert json.loads(started.stdout.strip().splitlines()[-1])["steps"] == 2
    # Now there is one: --resume-or-start resumes it (nothing left to do at step 2 of 2).
    again = _train("--config", config, "--out", run, "--resume-or-start", "--no-progress")
    assert again.returncode == 0, again.stderr
    assert "starting at step 0" not in again.stdout and "resuming at step 2" in again.stdout
