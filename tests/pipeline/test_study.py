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
    assert t1.rstrip().endswith("| 1 x 1 | 4 |") and "%" in t1.split("|")[7] and t1.split("|")[4] == " 3000 "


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
    assert "`hang`: no measurement on record" in text  # a rung with nothing on record says so
    empty = "\n".join(other_rungs(dataclasses.replace(cfg, study_results=str(tmp_path / "none"))))
    assert "`lift`: no measurement on record" in empty and "`hang`: no measurement on record" in empty

    # The project's current results (status.yaml) beside the studies: per rung and observation the newer wins.
    (results / "status.yaml").write_text(
        "rows:\n"
        "  - {task: lift, spec: cell_sim_privileged, method: TP, nfe: 10, path: lockstep, successes: 19, episodes: 20,"
        " date: '2026-12-20', machine: m, budget: '100 demos, 3000 x 256', reproduce: cmd-lift}\n"
        "  - {task: lift, spec: cell_sim_privileged, method: CFM, nfe: 10, path: lockstep, successes: 2, episodes: 20,"
        " date: '2026-12-02', machine: m, budget: b, reproduce: cmd-old}\n"
        "  - {task: hang, spec: cell_sim_privileged_relative, method: TP, nfe: 10, path: lockstep, successes: 67,"
        " episodes: 90, note: hung, date: '2026-12-23', machine: m, budget: '150 demos, 6000 x 256',"
        " reproduce: cmd-h}\n"
        "  - {task: place, spec: cell_sim_privileged, method: TP, nfe: 10, path: lockstep, successes: 1, episodes: 1,"
        " date: '2026-12-24', machine: m, budget: b, reproduce: cmd-place}\n")
    text = "\n".join(other_rungs(cfg))
    assert "19/20 = 95 %" in text and "cmd-lift" in text and "2026-12-20" in text  # newer than the lift study
    assert "lift_new" not in text and "cmd-old" not in text  # the study and the older row: replaced
    assert "67/90 = 74 %" in text and "150 demos, 6000 x 256" in text and "no measurement" not in text
    assert "cmd-place" not in text  # this job's own rung is this report's


def test_a_method_trains_with_its_own_steps_and_is_evaluated_at_its_own_last_checkpoints(tmp_path):
    """`training.method_steps` gives one method another budget (DP on `lift` needs ~4x TP's steps): its training
    runs that many steps, Table 1 evaluates its own last checkpoints, and every table names each method's steps."""
    import json

    from tp_policy_node.pipeline.config import TrainingConfig
    from tp_policy_node.pipeline.study_report import table1_record
    from tp_wam_bridge.config_io import ConfigError, from_dict

    training = TrainingConfig(steps=3000, threads=1, set={"ckpt_every": 1000, "keep_checkpoints": 2},
                              method_steps={"ddpm": 12000})
    config = StudyConfig(styles=("ph",), seeds=(0,), last_checkpoints=2, episodes=4, experiments=("table1",),
                         training=training)
    study = Study(config, tmp_path / "out", echo=lambda _m: None)
    steps = {m: sorted(e["step"] for e in study.evals if e["method"] == m) for m in ("ddpm", "cfm", "temporal")}
    assert steps == {"ddpm": [11000, 12000], "cfm": [2000, 3000], "temporal": [2000, 3000]}
    argv = {m: study.graph.stages[f"train_ph_{m}_s0"].build(study.graph.stages[f"train_ph_{m}_s0"]).argv
            for m in ("ddpm", "temporal")}
    assert argv["ddpm"][argv["ddpm"].index("--steps") + 1] == "12000"
    assert argv["temporal"][argv["temporal"].index("--steps") + 1] == "3000"
    # A method without an entry keeps its training's fingerprint: finished runs of older studies are not redone.
    plain = Study(StudyConfig(styles=("ph",), seeds=(0,), last_checkpoints=2, episodes=4, experiments=("table1",),
                              training=TrainingConfig(steps=3000, threads=1,
                                                      set={"ckpt_every": 1000, "keep_checkpoints": 2})),
                  tmp_path / "plain", echo=lambda _m: None)
    fp = {name: (plain.graph.stages[name].fingerprint, study.graph.stages[name].fingerprint)
          for name in ("train_ph_temporal_s0", "train_ph_ddpm_s0")}
    assert fp["train_ph_temporal_s0"][0] == fp["train_ph_temporal_s0"][1]
    assert fp["train_ph_ddpm_s0"][0] != fp["train_ph_ddpm_s0"][1]
    for e in study.evals:
        artifact = study.graph.stages[e["stage"]].artifact
        artifact.parent.mkdir(parents=True, exist_ok=True)
        artifact.write_text(json.dumps({"summary": _summary(4, 4, 1.0)}))
    text = results_markdown(study, "python tools/study.py --out X", tmp_path / "plots", "results/x")
    assert "3000 steps (DP (DDPM) 12000: each method's own budget) of batch 256" in text
    rows = {line.split("|")[2].strip(): line.split("|")[4].strip() for line in text.splitlines()
            if line.startswith("| ph |") and "+-" in line}
    assert rows == {"DP (DDPM)": "12000", "CFM": "3000", "TP": "3000"}
    record = table1_record(study, "python tools/study.py --out X", "2026-12-23 18:00 UTC")
    assert [r["steps"] for r in record["rows"]] == [12000, 3000, 3000]  # each row its method's own budget
    # Refused at the edge, naming the key: an unknown method, a budget that is not a positive integer, last
    # checkpoints that do not fit in a method's own steps or are not saved (steps not a multiple of ckpt_every).
    for bad, key in (({"gan": 10}, "method_steps"), ({"ddpm": 0}, "method_steps.ddpm"),
                     ({"ddpm": 1000}, "last_checkpoints"), ({"ddpm": 2500}, "multiple of ckpt_every")):
        try:
            from_dict(StudyConfig, {"last_checkpoints": 2, "training": {"steps": 3000, "method_steps": bad,
                                                                        "set": {"ckpt_every": 1000,
                                                                                "keep_checkpoints": 2}}})
        except ConfigError as exc:
            assert key in str(exc), (bad, exc)
        else:
            raise AssertionError(f"method_steps {bad} was accepted")
