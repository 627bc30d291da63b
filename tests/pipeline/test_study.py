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
    text = results_markdown(study, "python tools/study.py --out X", tmp_path / "plots", "results/x")
    for title in ("paper Table 1", "Success vs NFE", "inference noise scale", "number of demos",
                  "Training epsilon ablation", "Beyond the paper"):
        assert title in text, title
    demos_row = next(line for line in text.splitlines() if line.startswith("| training demos |"))
    assert demos_row.split("|")[2:6] == [" 5 ", " 10 ", " 20 ", " 40 "]
    assert not list(tmp_path.joinpath("out").glob("stages/*"))  # building the study ran nothing
    assert sorted(p.name for p in (tmp_path / "plots").glob("*.png")) == [
        "beyond.png", "success_vs_demos.png", "success_vs_nfe.png", "success_vs_noise.png"]
