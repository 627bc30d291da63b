"""`tools/demo.py --quick`: the whole pipeline runs, writes its report and artifacts, and a re-run skips it all.

The quick job's success rates are meaningless (a few training steps); these tests check the pipeline.
"""

from __future__ import annotations

import json
import re

import cv2
import h5py

from tp_policy_node.pipeline.config import quick_config
from tp_wam_bridge.config_io import read_mapping, to_dict


def test_quick_job_writes_report_with_every_section(quick_run):
    out, proc, wall = quick_run
    report = (out / "report" / "report.md").read_text()
    for section in ("## What was run", "## Success", "## Transport cost and straightness", "## Latency",
                    "## Training", "## Camera frames", "## Stage timings", "## Reproduce"):
        assert section in report, section
    assert "cores" in report and "commit" in report and "Versions:" in report
    assert "tools/demo.py --quick" in report
    for png in ("success_vs_nfe.png", "loss_curves.png", "contact_sheet.png"):
        img = cv2.imread(str(out / "report" / png))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100, png
    # One row per evaluation run of the quick plan, in the success table.
    for run in quick_config().runs:
        assert (out / "eval" / run.name / "eval.json").is_file()
    assert report.count("| TP |") >= 2 * 3  # success, transport, latency tables
    # The ceiling: the demos replayed through the bridge, beside the policies' rows.
    replay = json.loads((out / "eval" / "demo_replay" / "eval.json").read_text())
    s = replay["summary"]
    assert replay["checkpoint"]["method"] == "demo_replay" and s["episodes"] == quick_config().replay_episodes
    assert "**Ceiling**: the demos themselves" in report and f"{s['successes']}/{s['episodes']} succeeded" in report
    # The one-step student: its row (a series of its own, not TP's) and what it was trained on.
    student = json.loads((out / "eval" / "temporal_student_nfe1" / "eval.json").read_text())
    assert student["nfe"] == 1 and student["checkpoint"]["path"].endswith("train/temporal_student")
    assert report.count("| TP 1-step student | 1 |") == 3  # success, transport, latency tables
    assert "- **One-step student** (`train/temporal_student`" in report and "round 0: rollouts " in report
    assert "At 1 NFE (target >= 80%): TP 1-step student " in report  # the 1-NFE target, judged per row
    print(f"quick main job: {wall:.0f} s wall")


def test_quick_job_artifacts_are_real(quick_run):
    out, _, _ = quick_run
    cfg = quick_config()
    demos = json.loads((out / "demos" / "demos.json").read_text())
    assert demos["written"] == cfg.demos.episodes
    bags = sorted(p for p in (out / "demos").glob("demo_*") if p.is_dir())
    assert len(bags) == cfg.demos.episodes and all(any(b.glob("*.mcap")) for b in bags)
    with h5py.File(out / "data" / "demos.hdf5", "r") as f:
        assert len([k for k in f["data"] if k.startswith("demo_")]) == cfg.demos.episodes
    for m in cfg.training.methods:
        latest = (out / "train" / m / "checkpoints" / "LATEST").read_text().strip()
        meta = json.loads((out / "train" / m / "checkpoints" / latest / "policy.json").read_text())
        assert meta["method"]["name"] == m and meta["step"] == cfg.training.steps
    ev = json.loads((out / "eval" / "temporal_nfe10" / "eval.json").read_text())
    assert ev["summary"]["episodes"] == 2 and len(ev["episodes"]) == 2
    # The report says what the job keeps on disk: the bags as measured here, per demo too.
    bag_bytes = sum(f.stat().st_size for f in (out / "demos").rglob("*") if f.is_file())
    report = (out / "report" / "report.md").read_text()
    disk = re.search(r"Disk: bags `demos/` ([0-9.]+) MB \((\d+) demos, ([0-9.]+) MB per demo\)", report)
    assert disk, "no disk line in the report"
    assert abs(float(disk[1]) - bag_bytes / 1e6) <= 0.05 and int(disk[2]) == cfg.demos.episodes
    assert re.search(r"dataset `data/` [0-9.]+ MB", report)
    assert all(e["chunks"] > 0 and e["latency_ms"] for e in ev["episodes"])
    # The evaluation ran on the very simulated cell the demos were written with (one file, both recorded).
    sim_written = read_mapping(out / "sim_config.yaml")
    assert ev["sim_config"] == sim_written == read_mapping(out / "demos" / "sim_config.yaml")
    # ... and with the bridge configuration the job wrote (the shipped one, its executor from config.executor).
    assert ev["bridge_config"] == read_mapping(out / "bridge_config.yaml")
    assert ev["bridge_config"]["executor"] == to_dict(cfg.executor)
    video = ev["episodes"][0]["video"]
    cap = cv2.VideoCapture(video)
    assert cap.isOpened() and cap.get(cv2.CAP_PROP_FRAME_COUNT) >= 10
    ok, frame = cap.read()
    assert ok and frame.shape[1] == 2 * 320  # both cameras side by side
    # Every stage has its completion marker with timings.
    for name in ["demos", "dataset", *(f"train_{m}" for m in cfg.training.methods), "student_temporal",
                 *(f"eval_{r.name}" for r in cfg.runs), "eval_demo_replay"]:
        marker = json.loads((out / "stages" / f"{name}.json").read_text())
        assert marker["info"]["wall_s"] > 0 and marker["info"]["cpu_s"] > 0, name


def test_rerun_skips_every_finished_stage(quick_run, tool):
    out, _, _ = quick_run
    before = {p.name: p.stat().st_mtime_ns for p in (out / "stages").glob("*.json")}
    proc = tool("demo.py", "--quick", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "already finished (skipped): demos, dataset, train_temporal" in proc.stdout
    assert "start " not in proc.stdout  # nothing ran again
    after = {p.name: p.stat().st_mtime_ns for p in (out / "stages").glob("*.json")}
    assert before == after
    assert (out / "report" / "report.md").is_file()


def test_the_report_names_the_commits_its_evaluations_ran_on_when_they_differ():
    from tp_policy_node.pipeline.report import _evaluation_commits_note

    def row(commit, dirty=False):
        return {"eval": {"machine": {"git": {"commit": commit, "dirty": dirty}}}}

    head = {"commit": "b" * 40, "dirty": False}
    assert _evaluation_commits_note([row("b" * 40), row("b" * 40)], head) == ""
    note = _evaluation_commits_note([row("a" * 40), row("b" * 40, dirty=True)], head)
    assert note == f"; the evaluations ran on {'a' * 40}, {'b' * 40} (uncommitted changes)"
    assert _evaluation_commits_note([{"eval": {}}], head) == ""  # an eval.json from before commits were recorded
