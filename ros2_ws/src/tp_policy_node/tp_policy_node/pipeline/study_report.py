"""The study's results as Markdown tables and PNG plots (docs/results.md is written from this).

Each table is computed from the evaluation stages' eval.json files; numbers that are missing (a stage not run
yet) show as '-'. Success rates carry their episode counts so small samples are visible as such.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tp_policy_node.pipeline.config import METHOD_LABELS
from tp_policy_node.pipeline.report import MARKERS, _plt, _savefig, dodge_factors, log_ticks_at
from tp_policy_node.pipeline.study import TABLE1_METHODS


def _summary(study, stage: str) -> dict | None:
    path = study.graph.stages[stage].artifact
    try:
        return json.loads(Path(path).read_text())["summary"]
    except (OSError, json.JSONDecodeError, KeyError):
        return None


def _grasped(s: dict) -> float:
    """Share of episodes that reached 'grasped' (a phase short of success, so small differences stay visible)."""
    return float(s.get("phase_reached_rate", {}).get("grasped", 0.0))


def _rate(s: dict | None) -> str:
    if not s:
        return "-"
    return f"{100 * s['success_rate']:.0f}% ({s['successes']}/{s['episodes']}), grasped {100 * _grasped(s):.0f}%"


def _label(method: str) -> str:
    """Diffusion Policy is the paper's name for the DDPM baseline."""
    return "DP (DDPM)" if method == "ddpm" else METHOD_LABELS[method]


def table1_rows(study) -> tuple[list[dict], list[dict]]:
    """Table 1 as records: per (style, method) the Max / Average success over the last checkpoints (mean and std
    over seeds), the grasped rate, and the evaluations behind it; and Table 2's transport per (style, method)."""
    per = defaultdict(lambda: defaultdict(list))  # (style, method) -> seed -> [rates over checkpoints]
    transport = defaultdict(list)
    grasped = defaultdict(list)  # (style, method) -> grasped rate of every evaluation
    episodes = defaultdict(list)
    nfe = {}  # (style, method) -> the NFE it was evaluated at (the study's, from the method's default)
    for e in study.evals:
        if e["experiment"] != "table1":
            continue
        s = _summary(study, e["stage"])
        if s is None:
            continue
        key = (e["style"], e["method"])
        per[key][e["seed"]].append(s["success_rate"])
        grasped[key].append(_grasped(s))
        episodes[key].append(int(s["episodes"]))
        nfe[key] = e["nfe"]
        if s["transport_ee"]["mean"] is not None:
            transport[key].append((s["transport_ee"]["mean"], s["straightness_ee"]["mean"],
                                   s["latency_cpu_ms"]["median"]))
    rows = []
    for (style, method), seeds in sorted(per.items(), key=lambda kv: (kv[0][0], TABLE1_METHODS.index(
            kv[0][1]))):
        mx = [max(v) for v in seeds.values()]
        av = [float(np.mean(v)) for v in seeds.values()]
        rows.append({"style": style, "method": method, "nfe": nfe[(style, method)],
                     "steps": study.config.training.steps_for(method),
                     "max_mean": float(np.mean(mx)), "max_std": float(np.std(mx)),
                     "average_mean": float(np.mean(av)), "average_std": float(np.std(av)),
                     "grasped": float(np.mean(grasped[(style, method)])), "seeds": len(seeds),
                     "checkpoints": max(len(v) for v in seeds.values()),
                     "episodes_per_evaluation": min(episodes[(style, method)])})
    t2 = []
    for (style, method), vals in sorted(transport.items()):
        v = np.asarray(vals)
        t2.append({"style": style, "method": method, "transport_ee": float(v[:, 0].mean()),
                   "straightness_ee": float(v[:, 1].mean()), "latency_cpu_ms": float(v[:, 2].mean())})
    return rows, t2


def table1_lines(rows: list[dict]) -> list[str]:
    """Table 1 records as Markdown rows."""
    lines = ["| demos | method | NFE | training steps | Max success | Average success | grasped (mean) | seeds x "
             "checkpoints | episodes each |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['style']} | {_label(r['method'])} | {r['nfe']} | {r['steps']} | "
                     f"{100 * r['max_mean']:.1f} +- {100 * r['max_std']:.1f} | "
                     f"{100 * r['average_mean']:.1f} +- {100 * r['average_std']:.1f} | "
                     f"{100 * r['grasped']:.0f}% | {r['seeds']} x {r['checkpoints']} | "
                     f"{r['episodes_per_evaluation']} |")
    return lines


def table1(study) -> list[str]:
    """Table 1 (success over the last checkpoints) and Table 2 (transport) of a study as Markdown."""
    rows, transport = table1_rows(study)
    t2 = ["| demos | method | transport cost (EE) | straightness (EE) | latency CPU median [ms] |",
          "|---|---|---|---|---|"]
    for r in transport:
        t2.append(f"| {r['style']} | {_label(r['method'])} | {r['transport_ee']:.2f} | {r['straightness_ee']:.3f} "
                  f"| {r['latency_cpu_ms']:.1f} |")
    return table1_lines(rows) + [""] + t2


def table1_record(study, command: str, date_utc: str) -> dict:
    """What a main job's report shows of this study (pipeline/report.py "The other rungs"): its Table 1 with the
    task, observation, budget, command and date it was measured with."""
    c = study.config
    rows, transport = table1_rows(study)
    return {"study": c.name, "task": c.task, "spec": c.spec, "date_utc": date_utc, "command": command,
            "demos": c.demos, "steps": c.training.steps, "batch_size": c.training.batch_size,
            "preset": c.training.preset, "overrides": dict(c.training.set), "reduced": c.reduced(),
            "rows": rows, "transport": transport}


def sweep(study, experiment: str, key: str, label: str) -> tuple[list[str], dict]:
    rows = defaultdict(dict)
    for e in study.evals:
        if e["experiment"] != experiment:
            continue
        series = e.get("variant") or METHOD_LABELS.get(e["method"], e["method"])
        rows[series][e[key]] = _summary(study, e["stage"])
    xs = sorted({x for r in rows.values() for x in r})
    lines = [f"| {label} | " + " | ".join(str(x) for x in xs) + " |", "|---" * (len(xs) + 1) + "|"]
    for series, r in rows.items():
        lines.append(f"| {series} | " + " | ".join(_rate(r.get(x)) for x in xs) + " |")
    return lines, rows


def draw_sweep(ax, rows: dict, xlabel: str, log_x: bool = False) -> None:
    """Success per series against the sweep's x on `ax`; on a log x axis tied series are dodged sideways and
    every x plotted is a labelled tick. A sweep with no finished evaluation says so instead of an empty legend."""
    series = [(name, sorted((x, s["success_rate"]) for x, s in r.items() if s)) for name, r in rows.items()]
    series = [(name, pts) for name, pts in series if pts]
    dodges = dodge_factors(len(series)) if log_x else [1.0] * len(series)
    for (name, pts), dodge, marker in zip(series, dodges, MARKERS):
        ax.plot([p[0] * dodge for p in pts], [100 * p[1] for p in pts], marker=marker, linestyle="-", label=name)
    if log_x:
        log_ticks_at(ax, [p[0] for _, pts in series for p in pts])
    ax.set_xlabel(xlabel + (" (series offset sideways so ties stay visible)" if log_x and len(series) > 1 else ""))
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3, which="both")
    if series:
        ax.legend()
    else:
        ax.text(0.5, 0.5, "no finished evaluation yet", transform=ax.transAxes, ha="center", va="center")


def plot_sweep(rows: dict, path: Path, xlabel: str, log_x: bool = False) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4))
    draw_sweep(ax, rows, xlabel, log_x)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    _savefig(fig, path)
    return path


@dataclass(frozen=True)
class Sweep:
    """One sweep section: which evaluation label is the x axis, how the table and the plot name it."""

    x_key: str
    x_label: str
    title: str
    plot: str | None = None  # file stem of the plot (None: table only)
    alt: str = ""
    plot_x_label: str = ""
    log_x: bool = False


SWEEPS = {
    "nfe": Sweep("nfe", "NFE", "Success vs NFE (ph, seed 0; DDPM: DDIM below 100 steps)", "success_vs_nfe",
                 "success vs NFE", "NFE", log_x=True),
    "noise": Sweep("noise_scale", "noise scale s (g = s gamma; 0 = ODE)",
                   "Success vs inference noise scale (TP, 10 NFE)", "success_vs_noise", "success vs noise",
                   "inference noise scale s"),
    "demos": Sweep("demos", "training demos", "Success vs number of demos (TP, 10 NFE)", "success_vs_demos",
                   "success vs demos", "training demos"),
    "eps": Sweep("eps", "training epsilon", "Training epsilon ablation (TP, 10 NFE)"),
    "beyond": Sweep("nfe", "NFE", "Beyond the paper: velocity-projected source, Heun", "beyond", "beyond", "NFE",
                    log_x=True),
}


def results_markdown(study, command: str, plots_dir: Path, plots_rel: str) -> str:
    """The study's section of docs/results.md."""
    c = study.config
    out: list[str] = []
    reduced = c.reduced()
    out.append(f"Command: `{command}` (output folder `{study.out}`).")
    out.append("")
    if reduced:
        out.append("**Reduced protocol, not the paper's**: " + "; ".join(reduced) + ". Numbers below are from this "
                   "reduced run and must not be read as the paper's Table 1 protocol (3 seeds x 50 episodes per "
                   "checkpoint, last 3 checkpoints).")
        out.append("")
    own = "".join(f", {_label(m)} {n}" for m, n in sorted(c.training.method_steps.items()))
    steps = f"{c.training.steps} steps" + (f" ({own.removeprefix(', ')}: each method's own budget)" if own else "")
    out.append(f"Training: preset `{c.training.preset}`, {steps} of batch {c.training.batch_size}, "
               f"overrides {c.training.set}; {c.demos} demos per style; evaluation: held-out scenes from seed "
               f"{c.eval.seed}, latency `{c.eval.latency}`, replan `{c.eval.replan}`, episodes up to "
               f"{c.eval.max_episode_s} s.")
    out.append("")
    exp = set(c.experiments)
    if "table1" in exp:
        lines = table1(study)
        out += ["### Success over the last checkpoints (paper Table 1) and transport (paper Table 2)", "", *lines, ""]
    for key, sw in SWEEPS.items():
        if key not in exp:
            continue
        lines, rows = sweep(study, key, sw.x_key, sw.x_label)
        out += [f"### {sw.title}", "", *lines, ""]
        if sw.plot is not None:
            plot_sweep(rows, plots_dir / f"{sw.plot}.png", sw.plot_x_label, log_x=sw.log_x)
            out += [f"![{sw.alt}]({plots_rel}/{sw.plot}.png)", ""]
    return "\n".join(out)
