"""The study's graph and results writer, before anything has run (no stage executes here)."""

from __future__ import annotations

from tp_policy_node.pipeline.study import Study, StudyConfig
from tp_policy_node.pipeline.study_report import results_markdown


def test_results_of_an_unrun_study_list_every_experiment_including_shared_evaluations(tmp_path):
    study = Study(StudyConfig(), tmp_path / "out", echo=lambda _m: None)
    # The demos sweep's full-data point and the eps sweep's base point are the nfe experiment's TP evaluation:
    # run once, counted in each experiment with its labels.
    shared = [e for e in study.evals if e["stage"] == "eval_ph_temporal_s0_temporal_nfe10"]
    assert {e["experiment"] for e in shared} >= {"nfe", "demos", "eps"} and all(e["method"] == "temporal"
                                                                                 for e in shared)
    # The eps sweep's base point is the preset's own eps (0.1), and "beyond" sets the preset's source (time-aligned)
    # against the velocity-projected one and the paper's history source.
    eps = {e["eps"]: e["stage"] for e in study.evals if e["experiment"] == "eps"}
    assert eps[0.1] == "eval_ph_temporal_s0_temporal_nfe10" and eps[1.0] != eps[0.1]
    variants = {e["variant"] for e in study.evals if e["experiment"] == "beyond"}
    assert variants == {"aligned source, Euler", "aligned source, Heun", "velocity-projected source, Euler",
                        "history source, Euler"}
    text = results_markdown(study, "python tools/study.py --out X", tmp_path / "plots", "results/x")
    for title in ("paper Table 1", "Success vs NFE", "inference noise scale", "number of demos",
                  "Training epsilon ablation", "Beyond the paper"):
        assert title in text, title
    demos_row = next(line for line in text.splitlines() if line.startswith("| training demos |"))
    assert demos_row.split("|")[2:6] == [" 5 ", " 10 ", " 20 ", " 40 "]
    assert not list(tmp_path.joinpath("out").glob("stages/*"))  # building the study ran nothing
    assert sorted(p.name for p in (tmp_path / "plots").glob("*.png")) == [
        "beyond.png", "success_vs_demos.png", "success_vs_nfe.png", "success_vs_noise.png"]


def _summary(successes: int, episodes: int, grasped: float) -> dict:
    stat = {"count": 1, "mean": 1.0, "median": 1.0, "p95": 1.0, "max": 1.0}
    return {"episodes": episodes, "successes": successes, "success_rate": successes / episodes,
            "phase_reached_rate": {"grasped": grasped, "carried": 0.0, "aligned": 0.0, "hung": 0.0},
            "transport_ee": stat, "straightness_ee": stat, "latency_cpu_ms": stat}


def test_finished_evaluations_show_success_with_the_grasped_rate(tmp_path):
    """With every policy at 0 % success (the CPU budget), the grasped rate is what tells the rows apart."""
    import json

    study = Study(StudyConfig(styles=("ph",), seeds=(0,), last_checkpoints=1, experiments=("table1", "nfe")),
                  tmp_path / "out", echo=lambda _m: None)
    written = {}
    for e, (succ, grasp) in zip([e for e in study.evals if e["experiment"] in ("table1", "nfe")],
                                [(0, 0.25), (1, 0.5), (0, 0.75)] * 20):
        artifact = study.graph.stages[e["stage"]].artifact
        artifact.parent.mkdir(parents=True, exist_ok=True)
        if artifact not in written:
            artifact.write_text(json.dumps({"summary": _summary(succ, 4, grasp)}))
            written[artifact] = (succ, grasp)
    text = results_markdown(study, "python tools/study.py --out X", tmp_path / "plots", "results/x")
    row = next(line for line in text.splitlines() if line.startswith("| TP |") and "grasped" in line)
    stage = next(e["stage"] for e in study.evals if e["experiment"] == "nfe" and e["method"] == "temporal")
    succ, grasp = written[study.graph.stages[stage].artifact]
    assert f"{100 * succ / 4:.0f}% ({succ}/4), grasped {100 * grasp:.0f}%" in row
    t1 = [line for line in text.splitlines() if line.startswith("| ph | TP |")][0]
    assert t1.rstrip().endswith("| 1 x 1 | 4 |") and "%" in t1.split("|")[6]


def test_a_main_job_report_shows_the_other_rungs_of_the_last_study_runs(tmp_path):
    """tools/study.py's table1.json of a study on another task is what the main job's report prints as the
    other rungs: that task's rows with the study's budget, command and date; a study of the job's own task and
    an older study of the same task are left out."""
    import dataclasses
    import json

    from tp_policy_node.pipeline.config import MainJobConfig
    from tp_policy_node.pipeline.report import other_rungs
    from tp_policy_node.pipeline.study_report import table1_record

    results = tmp_path / "results"
    for name, task, date, succ in (("lift_new", "lift", "2026-12-17 03:00 UTC", 3),
                                   ("lift_old", "lift", "2026-12-01 03:00 UTC", 0),
                                   ("place_run", "place", "2026-12-17 04:00 UTC", 1)):
        study = Study(StudyConfig(name=name, task=task, styles=("ph",), seeds=(0,), last_checkpoints=1,
                                  experiments=("table1",), episodes=4), tmp_path / name, echo=lambda _m: None)
        for e in study.evals:
            artifact = study.graph.stages[e["stage"]].artifact
            artifact.parent.mkdir(parents=True, exist_ok=True)
            artifact.write_text(json.dumps({"summary": _summary(succ if e["method"] == "temporal" else 0, 4, 0.5)}))
        record = table1_record(study, f"python tools/study.py --out {name}", date)
        (results / name).mkdir(parents=True)
        (results / name / "table1.json").write_text(json.dumps(record))
    assert [(r["method"], r["max_mean"]) for r in record["rows"]] == [("ddpm", 0.0), ("cfm", 0.0),
                                                                       ("temporal", 0.25)]
    cfg = MainJobConfig(study_results=str(results))
    assert cfg.sim.task == "place"
    text = "\n".join(other_rungs(cfg))
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(rows) == 3 and all(r.startswith("| `lift` | privileged (state only) | 40 ph |") for r in rows)
    tp = next(r for r in rows if "| TP |" in r)
    assert "| 75 +- 0 % |" in tp and "1 x 1 x 4" in tp and "2026-12-17 03:00 UTC" in tp
    assert "python tools/study.py --out lift_new" in text and "lift_old" not in text and "place_run" not in text
    empty = "\n".join(other_rungs(dataclasses.replace(cfg, study_results=str(tmp_path / "none"))))
    assert "No study run of another task is on record" in empty
