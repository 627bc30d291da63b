"""The task of the simulated cell's ladder travels bag -> dataset -> checkpoint, and the refusals that guard it."""

from __future__ import annotations

import json

import pytest

from tp_policy_node.checkpoint import POLICY_JSON, CheckpointError, resolve_checkpoint_dir
from tp_policy_node.data.converter import convert_bags
from tp_policy_node.data.dataset_file import DatasetFile, DatasetWriter
from tp_policy_node.data.synthetic_bags import SyntheticBagOptions, write_synthetic_bag
from tp_policy_node.data.task import TaskMismatchError, bag_task
from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.runner import evaluate, load_policy
from tp_policy_node.train.trainer import Trainer
from tp_wam_bridge.config_io import ConfigError, from_dict
from tp_wam_bridge.sim.config import SimCellConfig, with_task


def _bag(tmp_path, spec, name, task=None, seed=0):
    data = (("tp.task", task),) if task else ()
    return write_synthetic_bag(tmp_path / "bags" / name, spec,
                               SyntheticBagOptions(duration_s=4.0, seed=seed, custom_data=data))


def test_task_round_trip_bag_dataset_checkpoint_and_evaluation_refusal(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict)
    bags = [_bag(tmp_path, spec, f"demo_{i:04d}", "lift", seed=i) for i in range(3)]
    meta = (bags[0] / "metadata.yaml").read_text()
    assert "tp.task" in meta and "lift" in meta  # `ros2 bag info` shows it
    assert bag_task(bags[0]) == "lift"
    out = tmp_path / "data" / "lift.hdf5"
    summary = convert_bags(bags, spec, out, progress=False)
    assert summary["output"], summary
    with DatasetFile(out) as ds:
        assert ds.attrs["task"] == "lift"
        names = ds.demo_names
        assert len(names) >= 3
        assert {ds.load_demo(n, keys=()).provenance["task"] for n in names} == {"lift"}
    trainer = Trainer(learn.tiny_config(out, steps=3), tmp_path / "run")
    trainer.run()
    ckpt = resolve_checkpoint_dir(tmp_path / "run")
    assert json.loads((ckpt / POLICY_JSON).read_text())["task"] == "lift"

    policy = load_policy(ckpt, spec)
    with pytest.raises(CheckpointError) as err:
        evaluate(ckpt, EvalConfig(episodes=1), spec, with_task(SimCellConfig(), "place"), policy=policy)
    assert "'lift'" in str(err.value) and "'place'" in str(err.value)


def test_a_dataset_mixing_tasks_is_refused_naming_two_demos(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict)
    bags = [_bag(tmp_path, spec, "demo_0000", "lift"), _bag(tmp_path, spec, "demo_0001", "lift", seed=1),
            _bag(tmp_path, spec, "demo_0002", "place", seed=2)]
    out = tmp_path / "data" / "mixed.hdf5"
    with pytest.raises(TaskMismatchError) as err:
        convert_bags(bags, spec, out, progress=False)
    text = str(err.value)
    assert "'lift'" in text and "'place'" in text and "demo_0002" in text  # the bag of the odd demo
    assert text.count("demo_") >= 2
    assert not out.exists()  # nothing half-written is left


def test_training_refuses_a_dataset_whose_demos_mix_tasks(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict)
    path = tmp_path / "mixed.hdf5"
    import numpy as np

    rng = np.random.default_rng(0)
    with DatasetWriter(path, spec) as w:
        for i, task in enumerate(("hang", "hang", "lift", "hang")):
            w.add_demo(learn.demo_arrays(spec, 30, rng, phase=0.5 * i), np.arange(30) * 0.1 + 100.0,
                       provenance={"task": task, "source_bag": f"bags/demo_{i:04d}"})
    with pytest.raises(TaskMismatchError) as err:
        Trainer(learn.tiny_config(path, steps=3), tmp_path / "run")
    assert "demo_0 is 'hang'" in str(err.value) and "demo_2 is 'lift'" in str(err.value)


def test_bags_without_a_task_record(tmp_path, learn, sim_spec_dict):
    spec = learn.tiny_spec(sim_spec_dict)
    real = _bag(tmp_path, spec, "real_recording")
    assert bag_task(real) is None  # a real recording: unknown, nothing refused for it
    old_sim = _bag(tmp_path, spec, "demo_0007", seed=7)
    (old_sim.parent / "demo_0007.json").write_text(json.dumps({"seed": 7, "style": "ph"}))
    assert bag_task(old_sim) == "hang"  # a simulated demo from before the ladder: the only task then
    # A dataset converted before the ladder (no task in the provenance) takes it from the demos' bags.
    import numpy as np

    from tp_policy_node.data.task import dataset_task

    path = tmp_path / "old.hdf5"
    with DatasetWriter(path, spec) as w:
        w.add_demo(learn.demo_arrays(spec, 20, np.random.default_rng(0)), np.arange(20) * 0.1,
                   provenance={"source_bag": str(old_sim)})
        w.add_demo(learn.demo_arrays(spec, 20, np.random.default_rng(1)), np.arange(20) * 0.1,
                   provenance={"source_bag": str(real)})
    with DatasetFile(path) as ds:
        assert dataset_task(ds) == "hang"


def test_an_unknown_task_lists_the_known_ones():
    with pytest.raises(ConfigError) as err:
        from_dict(SimCellConfig, {"task": "stack"})
    assert "'stack'" in str(err.value) and "lift, place, hang" in str(err.value)
    with pytest.raises(ConfigError, match="known tasks: lift, place, hang"):
        with_task(SimCellConfig(), "hang-it")
