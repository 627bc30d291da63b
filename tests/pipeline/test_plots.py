"""The report's and the study's plots: tied series visible, every NFE labelled, axes named, no legend warning."""

from __future__ import annotations

import warnings

import numpy as np

from tp_policy_node.pipeline.config import METHOD_LABELS, EvalRun, quick_config
from tp_policy_node.pipeline.report import _plt, draw_success_vs_nfe, episode_count_note, plot_losses
from tp_policy_node.pipeline.study import Study, StudyConfig
from tp_policy_node.pipeline.study_report import draw_sweep, results_markdown


def _row(method, nfe, rate, episodes=8, sampler=None):
    return {"method": method, "nfe": nfe, "success_rate": rate, "ci": (max(rate - 0.1, 0.0), min(rate + 0.2, 1.0)),
            "episodes": episodes, "name": f"{method}_nfe{nfe}", "run": EvalRun(method, nfe, episodes, sampler=sampler)}


def _series_points(ax):
    handles, labels = ax.get_legend_handles_labels()
    out = {}
    for h, label in zip(handles, labels):
        line = h.lines[0] if hasattr(h, "lines") else h  # errorbar containers hold their data line first
        out[label] = np.asarray(line.get_xdata(), dtype=float), np.asarray(line.get_ydata(), dtype=float)
    return out


def test_success_vs_nfe_keeps_tied_series_visible_and_labels_every_nfe():
    plt = _plt()
    rows = [_row("temporal", n, 0.0) for n in (1, 2, 4, 10)] + [_row("cfm", n, 0.0) for n in (1, 2, 4, 10)]
    rows += [_row("ddpm", 100, 0.0, sampler="ddpm"), _row("ddpm", 4, 0.0, sampler="ddim")]
    fig, ax = plt.subplots()
    draw_success_vs_nfe(ax, rows)
    fig.canvas.draw()
    pts = _series_points(ax)
    assert list(pts) == [METHOD_LABELS[m] for m in ("temporal", "cfm", "ddpm")]
    (tp_x, tp_y), (cfm_x, cfm_y) = list(pts.values())[:2]
    assert np.all(tp_y == cfm_y)  # tied at 0 %...
    px_tp = ax.transData.transform(np.c_[tp_x, tp_y])[:, 0]
    px_cfm = ax.transData.transform(np.c_[cfm_x, cfm_y])[:, 0]
    assert np.all(np.abs(px_tp - px_cfm) >= 5)  # ...but drawn side by side, at least 5 pixels apart
    assert np.all(np.abs(tp_x / np.array([1, 2, 4, 10]) - 1) < 0.1)  # and still at their NFE
    labels = [t.get_text() for t in ax.get_xticklabels() if t.get_visible()]
    assert labels == ["1", "2", "4", "10", "100"]
    assert [t.get_text() for t in ax.get_xminorticklabels() if t.get_text()] == []
    markers = {h.lines[0].get_marker() for h in ax.get_legend_handles_labels()[0]}
    assert len(markers) == 3
    plt.close(fig)


def test_loss_curves_name_the_y_axis(tmp_path, monkeypatch):
    from tp_policy_node.pipeline import report

    seen = {}
    real = report._savefig

    def keep(fig, path):
        seen["ylabels"] = [ax.get_ylabel() for ax in fig.axes]
        real(fig, path)

    monkeypatch.setattr(report, "_savefig", keep)
    logs = {m: [{"step": "1", "loss": "1.0", "val_loss": ""}, {"step": "2", "loss": "0.5", "val_loss": "0.6"}]
            for m in ("temporal", "cfm")}
    assert plot_losses(logs, tmp_path / "loss.png").is_file()
    assert seen["ylabels"] == ["loss (MSE, log scale)"] * 2


def test_an_unrun_study_plots_without_legend_warnings(tmp_path):
    study = Study(StudyConfig(), tmp_path / "out", echo=lambda _m: None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        results_markdown(study, "python tools/study.py --out X", tmp_path / "plots", "results/x")
    assert (tmp_path / "plots" / "success_vs_nfe.png").is_file()
    plt = _plt()
    fig, ax = plt.subplots()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        draw_sweep(ax, {"TP": {1: None, 2: None}}, "NFE", log_x=True)
    assert ax.get_legend() is None and any("no finished evaluation" in t.get_text() for t in ax.texts)
    plt.close(fig)


def test_study_nfe_sweep_dodges_ties_and_labels_every_nfe():
    plt = _plt()
    fig, ax = plt.subplots()
    rows = {"TP": {n: {"success_rate": 0.0} for n in (1, 2, 4, 10)},
            "CFM": {n: {"success_rate": 0.0} for n in (1, 2, 4, 10)},
            "DDPM": {n: {"success_rate": 0.0} for n in (2, 4, 10, 100)}}
    draw_sweep(ax, rows, "NFE", log_x=True)
    fig.canvas.draw()
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1", "2", "4", "10", "100"]
    (tp_x, _), (cfm_x, _), _ = _series_points(ax).values()
    assert np.all(tp_x != cfm_x)
    plt.close(fig)


def test_quick_report_says_why_episode_counts_differ():
    cfg = quick_config()
    rows = [_row(r.method, r.nfe, 0.0, episodes=r.episodes, sampler=r.sampler) for r in cfg.runs]
    note = episode_count_note(rows, cfg)
    assert "Episode counts differ per row (temporal_nfe10 2, temporal_nfe2 1" in note
    assert "`runs[].episodes`" in note and "headline run (temporal_nfe10) gets the most, 2" in note
    assert "--quick" in note
    same = [_row("temporal", 10, 0.0, episodes=5), _row("cfm", 10, 0.0, episodes=5)]
    assert episode_count_note(same, cfg) == ""
