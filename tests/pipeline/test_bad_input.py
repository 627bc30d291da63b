"""Bad input to the pipeline's tools and parts: clear errors naming the file, never a traceback or silent use."""

from __future__ import annotations

import json
import sys
import time

import pytest

from tp_policy_node.pipeline.config import EvalRun, MainJobConfig, TrainingConfig
from tp_policy_node.pipeline.jobs import Job, run_jobs
from tp_policy_node.pipeline.stages import PipelineError, StageStore, fingerprint
from tp_wam_bridge.config_io import ConfigError


def test_train_tool_names_a_corrupt_dataset(quick_run, tmp_path, tool):
    data = (quick_run[0] / "data" / "demos.hdf5").read_bytes()
    bad = tmp_path / "truncated.hdf5"
    bad.write_bytes(data[: len(data) // 3])
    proc = tool("train.py", "--data", str(bad), "--out", str(tmp_path / "run"), "--steps", "1")
    assert proc.returncode == 2
    assert f"train.py: {bad}: not a readable HDF5 file" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_train_tool_names_a_missing_dataset(tmp_path, tool):
    missing = tmp_path / "nowhere.hdf5"
    proc = tool("train.py", "--data", str(missing), "--out", str(tmp_path / "run"), "--steps", "1")
    assert proc.returncode == 2
    assert f"{missing}: dataset file does not exist" in proc.stderr and "Traceback" not in proc.stderr


def test_stage_marker_detects_a_modified_artifact(tmp_path):
    store = StageStore(tmp_path)
    art = tmp_path / "artifact.bin"
    art.write_bytes(b"complete artifact")
    fp = fingerprint("x", 1)
    assert store.status("x", fp) == "todo"
    store.mark("x", fp, art, {"wall_s": 1.0})
    assert store.status("x", fp) == "done"
    assert store.status("x", fingerprint("x", 2)) == "stale"
    art.write_bytes(b"complete artifacT")  # same size, other content
    with pytest.raises(PipelineError, match="artifact.bin differs from what the stage wrote"):
        store.status("x", fp)
    store.marker_path("x").write_text('{"name": "x", "fingerp')  # a marker cut short counts as not finished
    assert store.status("x", fp) == "todo"


def test_folder_marker_without_content_hash_still_sees_a_truncated_file(tmp_path):
    store = StageStore(tmp_path)
    folder = tmp_path / "bags"
    (folder / "a").mkdir(parents=True)
    (folder / "a" / "a.mcap").write_bytes(b"x" * 1000)
    store.mark("bags", "f", folder, {}, content_digest=False)
    assert json.loads(store.marker_path("bags").read_text())["artifact"] == "bags"  # relative: the folder moves
    assert store.status("bags", "f") == "done"
    (folder / "a" / "a.mcap").write_bytes(b"x" * 10)
    with pytest.raises(PipelineError, match="modified or is corrupt"):
        store.status("bags", "f")


def test_main_job_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="runs"):
        MainJobConfig(training=TrainingConfig(methods=("temporal",)), runs=(EvalRun("cfm", 10, 5),)).validate()
    with pytest.raises(ConfigError, match="methods"):
        TrainingConfig(methods=("gan",)).validate()
    # A run of the one-step student without a student config is refused.
    with pytest.raises(ConfigError, match="student"):
        MainJobConfig(student=None, runs=(EvalRun("temporal", 1, 5, student=True),)).validate()
    with pytest.raises(ConfigError, match="student"):
        EvalRun("cfm", 1, 5, student=True).validate()


def test_demo_tool_rejects_unknown_config_keys(tmp_path, tool):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("training: {stepz: 10}\n")
    proc = tool("demo.py", "--quick", "--config", str(cfg), "--out", str(tmp_path / "o"), "--plan")
    assert proc.returncode == 2 and "training.stepz" in proc.stderr
    cfg.write_text("executor: {kp: [750, 1000]}\nreplay_episodes: 2\n")  # an executor law of two joints
    proc = tool("demo.py", "--quick", "--config", str(cfg), "--out", str(tmp_path / "o"), "--plan")
    assert proc.returncode == 2 and "executor.kp: expected 7 items, got 2" in proc.stderr
    cfg.write_text("replay_episodes: -1\n")
    proc = tool("demo.py", "--quick", "--config", str(cfg), "--out", str(tmp_path / "o"), "--plan")
    assert proc.returncode == 2 and "replay_episodes" in proc.stderr


def test_demo_tool_without_the_student_drops_its_evaluation_unless_runs_name_it(tmp_path, tool):
    cfg = tmp_path / "no_student.yaml"
    cfg.write_text("student: null\n")
    proc = tool("demo.py", "--quick", "--config", str(cfg), "--out", str(tmp_path / "o"), "--plan")
    assert proc.returncode == 0, proc.stderr
    plan = proc.stdout.split("to run:")[1]
    assert "eval_temporal_nfe10" in plan and "student" not in plan
    # Runs written out in the YAML are the user's: a student run there without a student is refused.
    cfg.write_text("student: null\nruns: [{method: temporal, nfe: 1, episodes: 1, student: true}]\n")
    proc = tool("demo.py", "--quick", "--config", str(cfg), "--out", str(tmp_path / "o"), "--plan")
    assert proc.returncode == 2 and "student" in proc.stderr


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_scheduler_respects_dependencies_and_cores_and_measures_cpu(tmp_path):
    busy = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass\n"
    stamp = "import time, sys\nopen(sys.argv[1], 'a').write(f'{{time.time()}}\\n')\n"
    jobs = [
        Job("a", _py(busy + stamp.format()) + [str(tmp_path / "a")], tmp_path / "a.log"),
        Job("b", _py(busy + stamp.format()) + [str(tmp_path / "b")], tmp_path / "b.log"),
        Job("c", _py(stamp.format()) + [str(tmp_path / "c")], tmp_path / "c.log", deps=("a", "b")),
    ]
    t0 = time.time()
    run_jobs(jobs, slots=2, echo=lambda m: None)
    ends = {n: float((tmp_path / n).read_text()) for n in "abc"}
    assert ends["c"] >= max(ends["a"], ends["b"])  # c waited for both
    assert all(j.returncode == 0 for j in jobs)
    assert jobs[0].cpu_s >= 0.25 and jobs[1].cpu_s >= 0.25  # the child's own CPU time, from wait4
    assert ends["a"] - t0 < 30


def test_scheduler_stops_at_a_failed_job_and_shows_its_log(tmp_path):
    ran = tmp_path / "ran"
    jobs = [
        Job("bad", _py("import sys; print('something broke'); sys.exit(3)"), tmp_path / "bad.log"),
        Job("after", _py(f"open({str(ran)!r}, 'w')"), tmp_path / "after.log", deps=("bad",)),
    ]
    with pytest.raises(PipelineError, match=r"job 'bad' failed with exit status 3(.|\n)*something broke"):
        run_jobs(jobs, slots=1, echo=lambda m: None)
    assert not ran.exists()


def test_training_threads_set_the_training_jobs_threads_and_cores(tmp_path):
    import dataclasses

    from tp_policy_node.pipeline.config import quick_config
    from tp_policy_node.pipeline.main_job import MainJob

    cfg = quick_config()
    cfg = dataclasses.replace(cfg, training=dataclasses.replace(cfg.training, threads=2))
    jobs = {j.name: j for j in MainJob(cfg, tmp_path / "out", echo=lambda _m: None).plan()}
    train = [j for n, j in jobs.items() if n.startswith("train_")]
    assert len(train) == len(cfg.training.methods)
    for job in train:
        assert job.cores == 2 and job.argv[job.argv.index("--threads") + 1] == "2"
    assert all(j.cores == 1 for n, j in jobs.items() if n.startswith("eval_"))
    with pytest.raises(ConfigError, match="threads"):
        TrainingConfig(threads=0).validate()


def test_the_default_main_job_trains_temporal_policy_and_baselines_come_with_the_flag(tmp_path):
    from tp_policy_node.pipeline.config import baseline_runs, with_baselines
    from tp_policy_node.pipeline.main_job import MainJob

    cfg = MainJobConfig()
    assert cfg.training.methods == ("temporal",) and {r.method for r in cfg.runs} == {"temporal"}
    headline = next(r for r in cfg.runs if r.nfe == 10)
    assert headline.episodes >= 30 and headline.outcome_videos
    both = with_baselines(cfg)
    assert both.training.methods == ("temporal", "cfm", "ddpm")
    assert [r.name for r in both.runs] == [r.name for r in cfg.runs] + [r.name for r in baseline_runs()]
    assert with_baselines(both) == both  # adding them twice changes nothing
    plan = [j.name for j in MainJob(both, tmp_path / "out", echo=lambda _m: None).plan()]
    assert {"train_temporal", "train_cfm", "train_ddpm", "eval_ddpm_nfe100_ddpm"} <= set(plan)


def test_the_default_main_job_is_the_cameras_only_policy_and_privileged_is_one_config_away(tmp_path):
    """Issue 29: `make demo` runs the cameras-only policy (front + wrist JPEG, joint history, hand, the held hand
    command) with the recipe that placed the mug; docs/results/main_job_privileged.yaml is the privileged job as
    it was the default (100 demos, 3000 x 256, the student and the NFE sweep), and each stage gets its spec."""
    import argparse
    import importlib.util
    from pathlib import Path

    from tp_policy_node.pipeline.main_job import MainJob
    from tp_policy_node.pipeline.report import observation_kind

    cfg = MainJobConfig()
    assert cfg.spec == "cell_sim_jpeg_held" and observation_kind(cfg.spec) == "cameras"
    assert (cfg.demos.episodes, cfg.training.steps, cfg.training.batch_size) == (250, 6000, 128)
    assert cfg.training.set == {"policy.inference.snap_levels": True} and cfg.student is None
    jobs = {j.name: j for j in MainJob(cfg, tmp_path / "cam", echo=lambda _m: None).plan()}
    assert "--no-cameras" not in jobs["demos"].argv
    train = jobs["train_temporal"].argv
    assert train[train.index("--batch-size") + 1] == "128" and "policy.inference.snap_levels=true" in train

    root = Path(__file__).resolve().parents[2]
    loader = importlib.util.spec_from_file_location("demo_tool", root / "tools" / "demo.py")
    demo_tool = importlib.util.module_from_spec(loader)
    loader.loader.exec_module(demo_tool)
    args = argparse.Namespace(quick=False, config=str(root / "docs/results/main_job_privileged.yaml"))
    priv = demo_tool.load_config(args)
    assert priv.spec == "cell_sim_privileged" and observation_kind(priv.spec).startswith("privileged")
    assert (priv.demos.episodes, priv.training.steps, priv.training.batch_size) == (100, 3000, 256)
    assert priv.training.set == {"policy.inference.snap_levels": False} and priv.student is not None
    assert {r.nfe for r in priv.runs} == {1, 2, 4, 10}
    # The 1-NFE target is judged on >= 30 episodes of the plain policy and of its one-step student.
    assert [(r.series, r.episodes) for r in priv.runs if r.nfe == 1] == [("temporal", 30), ("temporal_student", 30)]
    jobs = {j.name: j for j in MainJob(priv, tmp_path / "priv", echo=lambda _m: None).plan()}
    assert "--no-cameras" in jobs["demos"].argv and "student_temporal" in jobs


def test_demos_record_the_cameras_only_for_a_policy_that_looks_through_one(tmp_path):
    """demos.cameras: auto -> sim_demos.py --no-cameras for the state-only default, cameras kept for cell_sim;
    record keeps them; skip on a cameras spec is refused at validation, naming the key."""
    import dataclasses

    from tp_policy_node.pipeline.config import DemosConfig, quick_config
    from tp_policy_node.pipeline.main_job import MainJob

    def demos_argv(cfg):
        jobs = {j.name: j for j in MainJob(cfg, tmp_path / cfg.spec, echo=lambda _m: None).plan()}
        return jobs["demos"].argv

    quick = quick_config()
    assert quick.spec == "cell_sim" and "--no-cameras" not in demos_argv(quick)
    priv = dataclasses.replace(quick, spec="cell_sim_privileged")
    assert "--no-cameras" in demos_argv(priv)
    keep = dataclasses.replace(priv, demos=dataclasses.replace(priv.demos, cameras="record"))
    assert "--no-cameras" not in demos_argv(keep)
    with pytest.raises(ConfigError, match="cameras"):
        dataclasses.replace(quick, demos=DemosConfig(episodes=3, cameras="skip")).validate()


def test_demos_teleop_reaches_the_demo_writer_and_only_a_changed_operator_redoes_the_demos(tmp_path):
    """demos.teleop: written as the demos' TeleoperatorConfig (sim_demos.py --teleop-config, the style from
    demos.style); the default operator keeps the demos stage's fingerprint of before the option; bad values are
    refused naming the key."""
    import dataclasses
    from pathlib import Path

    from tp_policy_node.pipeline.config import DemosConfig, quick_config
    from tp_policy_node.pipeline.main_job import MainJob
    from tp_wam_bridge.config_io import load_yaml, to_dict
    from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig

    def demos_stage(cfg, out):
        job = MainJob(cfg, out, echo=lambda _m: None)
        jobs = {j.name: j for j in job.plan()}
        return job.graph, job.graph.stages["demos"], jobs["demos"]

    quick = quick_config()
    graph, stage, _ = demos_stage(quick, tmp_path / "a")
    before = {k: v for k, v in to_dict(quick.demos).items() if k != "teleop"}  # the record before the option
    assert stage.fingerprint == fingerprint("demos", quick.spec, before, graph._sim_record())
    offset = dataclasses.replace(quick, demos=dataclasses.replace(
        quick.demos, style="mh", teleop=TeleoperatorConfig(hang_approach_offset_m=0.03)))
    _, stage2, job2 = demos_stage(offset, tmp_path / "b")
    assert stage2.fingerprint != stage.fingerprint
    path = Path(job2.argv[job2.argv.index("--teleop-config") + 1])
    job2.prepare()
    assert load_yaml(TeleoperatorConfig, path) == TeleoperatorConfig(style="mh", hang_approach_offset_m=0.03)
    with pytest.raises(ConfigError, match="teleop.style"):
        DemosConfig(teleop=TeleoperatorConfig(style="mh")).validate()
    with pytest.raises(ConfigError, match="teleop.hang_approach_offset_m"):
        DemosConfig(teleop=TeleoperatorConfig(hang_approach_offset_m=-0.01)).validate()
    # The report's Demos line names what differs from the default operator (and nothing for the default).
    from tp_policy_node.pipeline.report import _operator_changes

    assert "{'hang_approach_offset_m': 0.03} (`demos.teleop`)" in _operator_changes(offset.demos)
    assert _operator_changes(quick.demos) == ""
