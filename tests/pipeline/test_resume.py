"""Interrupted main jobs: finished stages are picked up, half-written artifacts never used, bad artifacts refused.

Each test works on a copy of the quick run (training runs hard-linked: the pipeline only ever replaces their
files, never writes into them), so the shared run stays intact.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import pytest

from tp_policy_node.pipeline.config import quick_config
from tp_policy_node.pipeline.jobs import run_jobs
from tp_policy_node.pipeline.main_job import MainJob
from tp_policy_node.pipeline.stages import PipelineError
from tp_wam_bridge.config_io import read_mapping, to_dict
from tp_wam_bridge.control.config import load_bridge_config


def copy_run(src: Path, dst: Path, demos: bool = True) -> Path:
    dst.mkdir(parents=True)
    for item in src.iterdir():
        if item.name == "demos":
            if demos:
                os.symlink(item, dst / "demos")
        elif item.name == "train":
            shutil.copytree(item, dst / "train", copy_function=os.link)
        elif item.is_dir():
            shutil.copytree(item, dst / item.name)
        else:
            shutil.copy2(item, dst / item.name)
    return dst


def names(jobs) -> list[str]:
    return [j.name for j in jobs]


def quiet(_msg: str) -> None:
    pass


def test_interrupted_evaluation_is_redone_and_its_partial_output_ignored(quick_run, tmp_path):
    out = copy_run(quick_run[0], tmp_path / "run")
    (out / "stages" / "eval_temporal_nfe2.json").unlink()  # the job died before its marker
    partial = out / "eval" / "temporal_nfe2" / "eval.json"
    partial.write_text('{"summary": {"success_rate": 1.0, "episo')  # ... while writing its output
    job = MainJob(quick_config(), out, echo=quiet)
    jobs = job.plan()
    assert names(jobs) == ["eval_temporal_nfe2"]
    assert partial.exists()  # planning touches nothing ...
    jobs[0].prepare()
    assert not partial.exists()  # ... the job removes the half-written output before it starts
    run_jobs(jobs, 2, echo=quiet)
    report = json.loads(partial.read_text())
    assert report["summary"]["episodes"] == 1
    assert job.store.status("eval_temporal_nfe2", job.fp_eval(quick_config().runs[1])) == "done"


def test_interrupted_training_resumes_from_its_newest_checkpoint(quick_run, tmp_path):
    out = copy_run(quick_run[0], tmp_path / "run")
    (out / "stages" / "train_cfm.json").unlink()
    job = MainJob(quick_config(), out, echo=quiet)
    jobs = job.plan()
    assert names(jobs) == ["train_cfm", "eval_cfm_nfe10", "eval_cfm_nfe2"]  # and its evaluations, nothing else
    train = jobs[0]
    assert "--resume" in train.argv
    run_jobs(jobs, 2, echo=quiet)
    log = (out / "logs" / "train_cfm.log").read_text()
    assert "resuming at step 30" in log
    assert all(job.store.marker(n) is not None for n in names(jobs))


def test_an_interrupted_student_goes_on_after_its_last_finished_round(quick_run, tmp_path):
    out = copy_run(quick_run[0], tmp_path / "run")  # a moved run folder: the teacher is found by identity
    (out / "stages" / "student_temporal.json").unlink()
    job = MainJob(quick_config(), out, echo=quiet)
    jobs = job.plan()
    assert names(jobs) == ["student_temporal", "eval_temporal_student_nfe1"]
    assert "--resume" in jobs[0].argv
    run_jobs(jobs, 2, echo=quiet)
    assert "resuming after round 0" in (out / "logs" / "student_temporal.log").read_text()
    assert len((out / "train" / "temporal_student" / "rounds.jsonl").read_text().splitlines()) == 1


def test_half_written_demos_are_never_used(quick_run, tmp_path):
    out = copy_run(quick_run[0], tmp_path / "run", demos=False)
    (out / "stages" / "demos.json").unlink()
    partial = out / "demos.partial" / "demo_0000"
    partial.mkdir(parents=True)
    (partial / "demo_0000_0.mcap").write_bytes(b"\x89MCAP0\r\n truncated")
    job = MainJob(quick_config(), out, echo=quiet)
    jobs = job.plan()
    cfg = quick_config()
    # Everything downstream of the demos runs again, and the trainings start afresh (no resume on new data).
    assert names(jobs) == ["demos", "dataset", *(f"train_{m}" for m in cfg.training.methods), "student_temporal",
                           *(f"eval_{r.name}" for r in cfg.runs), "eval_demo_replay"]
    assert not any("--resume" in j.argv for j in jobs)  # the trainings start afresh on the new data
    assert job.store.marker("dataset") is not None  # planning touched nothing
    jobs[0].prepare()  # what the demos job does when it starts:
    assert not (out / "demos.partial" / "demo_0000").exists()  # the half-written demos are gone
    for stage in ("dataset", "train_temporal", "eval_temporal_nfe10", "eval_demo_replay"):
        assert job.store.marker(stage) is None  # and no stage computed from the old demos passes for finished
    jobs[2].prepare()
    assert not (out / "train" / "temporal" / "checkpoints").exists()


def test_modified_dataset_is_refused_with_its_name(quick_run, tmp_path):
    out = copy_run(quick_run[0], tmp_path / "run")
    with open(out / "data" / "demos.hdf5", "ab") as f:
        f.write(b"garbage")
    with pytest.raises(PipelineError, match=r"data/demos\.hdf5 differs from what the stage wrote.*corrupt"):
        MainJob(quick_config(), out, echo=quiet).plan()


def test_missing_dataset_is_refused_with_its_name(quick_run, tmp_path):
    out = copy_run(quick_run[0], tmp_path / "run")
    (out / "data" / "demos.hdf5").unlink()
    with pytest.raises(PipelineError, match=r"artifact .*data/demos\.hdf5 is missing"):
        MainJob(quick_config(), out, echo=quiet).plan()


def test_changed_training_settings_redo_training_and_evaluation_only(quick_run, tmp_path):
    out = copy_run(quick_run[0], tmp_path / "run")
    cfg = quick_config()
    cfg = dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, steps=31))
    messages = []
    job = MainJob(cfg, out, echo=messages.append)
    jobs = job.plan()
    assert names(jobs) == [*(f"train_{m}" for m in cfg.training.methods), "student_temporal",
                           *(f"eval_{r.name}" for r in cfg.runs)]
    assert not any("--resume" in j.argv for j in jobs)  # another configuration's checkpoints are not continued
    # The demo replay reads the dataset only: new training settings leave it finished.
    assert job.skipped == ["demos", "dataset", "eval_demo_replay"]
    assert any("settings changed" in m for m in messages)


def test_a_changed_preset_recipe_redoes_its_training(quick_run, tmp_path, monkeypatch):
    """The train stage's fingerprint holds the preset's values, not only its name: a library whose cpu preset
    trains differently retrains a finished run (here: another history augmentation in PRESET_TRAINING)."""
    from tp_policy_node.train import config as train_config

    out = copy_run(quick_run[0], tmp_path / "run")
    cfg = quick_config()
    recipe = dict(train_config.PRESET_TRAINING["cpu"], data={"history_noise": {"offset": 0.3, "jitter": 0.0}})
    monkeypatch.setitem(train_config.PRESET_TRAINING, "cpu", recipe)
    job = MainJob(cfg, out, echo=quiet)
    jobs = job.plan()
    assert names(jobs) == [*(f"train_{m}" for m in cfg.training.methods), "student_temporal",
                           *(f"eval_{r.name}" for r in cfg.runs)]
    assert job.skipped == ["demos", "dataset", "eval_demo_replay"]


def test_plan_only_changes_nothing(quick_run, tmp_path, tool):
    out = copy_run(quick_run[0], tmp_path / "run")
    (out / "stages" / "train_ddpm.json").unlink()
    before = sorted(str(p.relative_to(out)) for p in out.rglob("*"))
    proc = tool("demo.py", "--quick", "--out", str(out), "--plan")
    assert proc.returncode == 0, proc.stderr
    assert "to run:   train_ddpm, eval_ddpm_nfe100_ddpm, eval_ddpm_nfe4_ddim" in proc.stdout
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*")) == before


def test_changed_scene_redoes_everything_and_reaches_demos_and_evaluations(quick_run, tmp_path):
    out = copy_run(quick_run[0], tmp_path / "run", demos=False)  # the demos job would delete the shared ones
    cfg = quick_config()
    scene = dataclasses.replace(cfg.sim.scene, mug_x_m=(0.66, 0.68))
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, scene=scene))
    job = MainJob(cfg, out, echo=quiet)
    jobs = job.plan()
    # The scene is part of what the demos and the evaluations were made from: nothing is reused.
    assert names(jobs)[0] == "demos" and job.skipped == []
    demos, evals = jobs[0], [j for j in jobs if j.name.startswith("eval_")]
    sim_file = out / "sim_config.yaml"
    for j in [demos, *evals]:
        assert j.argv[j.argv.index("--sim-config") + 1] == str(sim_file)
    assert (out / "stages" / "demos.json").exists()  # planning touches nothing ...
    demos.prepare()  # ... the job writes the file when it starts
    from tp_wam_bridge.sim.config import load_sim_config

    assert load_sim_config(sim_file).scene.mug_x_m == (0.66, 0.68)
    assert not (out / "stages" / "demos.json").exists()  # and its stale marker went with it


def test_changed_executor_gains_redo_the_evaluations_only(quick_run, tmp_path):
    """The executor law is part of every evaluation (and the demo replay), and of nothing upstream."""
    out = copy_run(quick_run[0], tmp_path / "run")
    cfg = quick_config()
    stiff = dataclasses.replace(cfg.executor, kp=(750.0, 1000.0, 400.0, 200.0, 10.0, 10.0, 2.5))
    job = MainJob(dataclasses.replace(cfg, executor=stiff), out, echo=quiet)
    jobs = job.plan()
    # The student's rollouts run on the executor too: it is trained again.
    assert names(jobs) == ["student_temporal", *(f"eval_{r.name}" for r in cfg.runs), "eval_demo_replay"]
    assert job.skipped == ["demos", "dataset", *(f"train_{m}" for m in cfg.training.methods)]
    jobs[0].prepare()  # writes the bridge configuration the evaluations are given
    written = read_mapping(out / "bridge_config.yaml")
    assert written["executor"]["kp"] == list(stiff.kp) and written["teleop"] == to_dict(load_bridge_config().teleop)
    assert all("--bridge-config" in j.argv for j in jobs)


def test_a_checkpoint_evaluated_with_its_int8_export_keeps_its_training_stage(quick_run, tmp_path, tool):
    # The user's flow: the main job, then tools/evaluate.py on its checkpoint with the default backend (auto
    # builds <checkpoint>/export/), then the main job again: it must skip every stage, not refuse the training.
    out = copy_run(quick_run[0], tmp_path / "run")
    proc = tool("evaluate.py", "--ckpt", str(out / "train" / "temporal"), "--episodes", "1", "--backend", "int8",
                "--quiet")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert list((out / "train" / "temporal" / "checkpoints").glob("*/export/export.json"))
    proc = tool("demo.py", "--quick", "--out", str(out))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "start " not in proc.stdout and "train_temporal" in proc.stdout  # every stage skipped
    # The report of the copied folder names the copy's own videos (eval.json recorded the original's paths).
    report = (out / "report" / "report.md").read_text()
    assert "`eval/temporal_nfe10/videos/episode_000" in report and str(quick_run[0]) not in report
    # ... while a change to what the training wrote is still refused, naming the stage.
    latest = (out / "train" / "temporal" / "checkpoints" / "LATEST").read_text().strip()
    meta = out / "train" / "temporal" / "checkpoints" / latest / "policy.json"
    meta.unlink()  # a hard link into the shared quick run: replace it, never write through it
    meta.write_text("{}")
    proc = tool("demo.py", "--quick", "--out", str(out))
    assert proc.returncode != 0 and "stage 'train_temporal'" in proc.stderr
