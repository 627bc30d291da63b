"""The main job's report: report/report.md and its PNG plots, from the stages' artifacts and markers.

Everything in it is read back from files the stages wrote (eval.json, training logs, demos.json, the dataset
summary, the completion markers with their timings), so a resumed run reports the stages it skipped too.
Plots: success vs NFE (every method), loss curves, and the contact sheet of camera frames of the headline run.
"""

from __future__ import annotations

import csv
import json
import os
import shlex
import shutil
import sys
import time
from pathlib import Path

from tp_policy_node.evaluation.machine import machine_info
from tp_policy_node.pipeline.config import METHOD_LABELS, SERIES_LABELS, STUDENT_SERIES
from tp_policy_node.serve.params import DEPLOYED_BACKEND
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.config_io import ConfigError, atomic_write_text, to_dict
from tp_wam_bridge.sim.scene import PHASES
from tp_wam_bridge.sim.teleoperator import TeleoperatorConfig


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _operator_changes(demos) -> str:
    """The scripted operator's settings that differ from the default (demos.teleop), for the Demos line."""
    mine, default = to_dict(demos.teleop), to_dict(TeleoperatorConfig())
    changed = {k: v for k, v in mine.items() if v != default[k] and k != "style"}
    return f"; the operator differs from the default in {changed} (`demos.teleop`)" if changed else ""


def _fmt(x, digits: int = 2, unit: str = "") -> str:
    if x is None:
        return "-"
    return f"{x:.{digits}f}{unit}"


def _pct(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def _savefig(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    tmp = path.with_name(f".{path.stem}.partial.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


MARKERS = ("o", "s", "^", "D", "v", "P")
DODGE_DEX = 0.035  # series i of n is drawn at x * 10^(DODGE_DEX (i - (n-1)/2)): tied points stay side by side


def dodge_factors(n: int) -> list[float]:
    """Multiplicative x offsets on a log axis for n series, so that series with equal values (e.g. two methods
    both at 0 %) do not hide each other; the offset is a few pixels and the ticks stay at the true values."""
    return [10 ** (DODGE_DEX * (i - (n - 1) / 2)) for i in range(n)]


def log_ticks_at(ax, values) -> None:
    """A log x axis with a labelled tick at every value plotted (1, 2, 4, 10, 100), no other labels."""
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    ticks = sorted({float(v) for v in values})
    ax.set_xscale("log")
    ax.xaxis.set_major_locator(FixedLocator(ticks))
    ax.set_xticklabels([f"{t:g}" for t in ticks])
    ax.xaxis.set_minor_locator(NullLocator())
    ax.xaxis.set_minor_formatter(NullFormatter())
    if ticks:
        ax.set_xlim(ticks[0] / 1.35, ticks[-1] * 1.35)


def draw_success_vs_nfe(ax, rows: list[dict]) -> None:
    """Success rate with its 95% interval per method against NFE, on `ax` (tied series dodged, every NFE labelled)."""
    methods = [m for m in ("temporal", STUDENT_SERIES, "cfm", "ddpm") if any(r["method"] == m for r in rows)]
    for method, dodge, marker in zip(methods, dodge_factors(len(methods)), MARKERS):
        pts = sorted((r["nfe"], r["success_rate"], r["ci"]) for r in rows if r["method"] == method)
        x = [p[0] * dodge for p in pts]
        y = [100 * p[1] for p in pts]
        err = [[100 * (p[1] - p[2][0]) for p in pts], [100 * (p[2][1] - p[1]) for p in pts]]
        ax.errorbar(x, y, yerr=err, marker=marker, capsize=3, label=SERIES_LABELS[method])
    log_ticks_at(ax, [r["nfe"] for r in rows])
    ax.set_xlabel("NFE (network evaluations per chunk; series offset sideways so ties stay visible)")
    ax.set_ylabel("success rate [%] (95% interval)")
    ax.set_ylim(-5, 105)
    ax.grid(alpha=0.3, which="both")
    if methods:
        ax.legend()
    ax.set_title("Closed-loop success vs NFE (held-out scenes)")


def plot_success_vs_nfe(rows: list[dict], path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4))
    draw_success_vs_nfe(ax, rows)
    fig.tight_layout()
    _savefig(fig, path)
    return path


def read_train_log(run_dir: Path) -> list[dict]:
    path = run_dir / "log.csv"
    if not path.is_file():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def plot_losses(logs: dict[str, list[dict]], path: Path) -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, max(1, len(logs)), figsize=(4.2 * max(1, len(logs)), 3.6), squeeze=False)
    for ax, (method, rows) in zip(axes[0], logs.items()):
        tr = [(int(r["step"]), float(r["loss"])) for r in rows if r.get("loss")]
        va = [(int(r["step"]), float(r["val_loss"])) for r in rows if r.get("val_loss")]
        if tr:
            ax.plot(*zip(*tr), lw=1, label="train")
        if va:
            ax.plot(*zip(*va), "o-", ms=3, label="validation (EMA)")
        ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.set_ylabel("loss (MSE, log scale)")
        ax.set_title(f"{METHOD_LABELS.get(method, method)} loss")
        ax.grid(alpha=0.3)
        if tr or va:
            ax.legend()
    fig.tight_layout()
    _savefig(fig, path)
    return path


def episode_count_note(rows: list[dict], cfg) -> str:
    """Why the success table's rows ran different numbers of episodes ('' when they all ran the same)."""
    counts = [r["episodes"] for r in rows]
    if len(set(counts)) < 2:
        return ""
    head = next((r for r in rows if (r["method"], r["nfe"]) == tuple(cfg.headline) and not r["run"].sampler), None)
    listed = ", ".join(f"{r['name']} {r['episodes']}" for r in rows)
    why = (f"the headline run ({head['name']}) gets the most, {head['episodes']}, because the target is judged on "
           "it; the others get fewer" if head is not None and head["episodes"] == max(counts)
           else "they are sized")
    text = (f"Episode counts differ per row ({listed}): each run's count is set in the job config "
            f"(`runs[].episodes`); {why} so that the whole job fits its time budget on {cfg.cores} cores (a "
            "100-NFE run costs 100 network evaluations per chunk). Compare rows by their 95% intervals, which "
            "widen as the count shrinks.")
    if cfg.name == "quick":
        text += (" In this `--quick` variant one episode per other run only checks that each method, NFE and "
                 "sampler runs end to end.")
    return text


def _run_rows(job) -> list[dict]:
    rows = []
    for run in job.config.runs:
        ev = _read_json(job.eval_dir(run.name) / "eval.json")
        if ev is None:
            continue
        s = ev["summary"]
        rows.append({
            "run": run, "name": run.name, "method": run.series, "nfe": ev["nfe"], "sampler": ev["sampler"],
            "episodes": s["episodes"], "successes": s["successes"], "success_rate": s["success_rate"],
            "ci": s["success_ci95"], "phases": s["phase_reached_rate"], "tts": s["time_to_success_s"]["mean"],
            "lat": s["latency_ms"], "lat_cpu": s["latency_cpu_ms"], "delay": s["delivery_delay_ms"],
            "transport": s["transport_ee"]["mean"], "straight": s["straightness_ee"]["mean"],
            "transport_j": s["transport_joint_normalized"]["mean"],
            "straight_j": s["straightness_joint_normalized"]["mean"],
            "rejected": s["chunks_rejected"], "chunks": s["chunks"], "eval": ev,
            "seeds": ev["seeds"], "dir": job.eval_dir(run.name),
        })
    return rows


def _video_in_run(job, row: dict, recorded: str | None) -> Path | None:
    """An episode's video as this run folder holds it, relative to the folder. eval.json records the absolute path
    at evaluation time, which a moved or copied run folder no longer matches: the run's own copy is looked for
    first (its evaluation's videos/), then the recorded path (shown absolute where it lies elsewhere)."""
    if not recorded:
        return None
    own = Path(row["dir"]) / "videos" / Path(recorded).name
    if own.is_file():
        return own.resolve().relative_to(job.out.resolve())
    elsewhere = Path(recorded)
    return elsewhere.resolve() if elsewhere.is_file() else None


def _commit_label(git: dict | None) -> str | None:
    if not git or not git.get("commit"):
        return None
    return git["commit"] + (" (uncommitted changes)" if git.get("dirty") else "")


def _evaluation_commits_note(rows: list[dict], report_git: dict) -> str:
    """Where the evaluations ran on another commit than the one checked out when the report is written (the user
    committed during the job, or the report was rebuilt later), name theirs: the report's commit alone would
    claim code that never ran."""
    ran = sorted({label for r in rows if (label := _commit_label(r["eval"].get("machine", {}).get("git")))})
    if not ran or ran == [_commit_label(report_git)]:
        return ""
    return "; the evaluations ran on " + ", ".join(ran)


def _stage_rows(job) -> list[tuple[str, float, float, float | None]]:
    out = []
    for marker in sorted(job.store.dir.glob("*.json")) if job.store.dir.is_dir() else []:
        rec = _read_json(marker)
        if rec is None:
            continue
        info = rec.get("info", {})
        rss = info.get("peak_rss_mb")
        out.append((rec["name"], float(info.get("wall_s", 0.0)), float(info.get("cpu_s", 0.0)),
                    float(rss) if rss else None))
    order = ["demos", "dataset"] + [f"train_{m}" for m in job.config.training.methods]
    out.sort(key=lambda r: (order.index(r[0]) if r[0] in order else len(order), r[0]))
    return out


def observation_kind(spec_name: str) -> str:
    """'cameras', 'privileged (state only)', ... of a spec (its name or YAML path); '?' if it cannot be read."""
    try:
        return load_cell_spec(spec_name).observation_kind
    except (ConfigError, OSError):
        return "?"


def observation_note(spec_name: str) -> str:
    """What the policies observe, said in every report: privileged observations are named as such."""
    kind = observation_kind(spec_name)
    note = f"`{kind}` (cell spec `{spec_name}`)"
    if kind.startswith("privileged"):
        note += (": the policy reads the simulator's true scene state (mug pose, coaster, peg), which no real cell "
                 "measures; a cameras-only policy is what the real cell can run")
    return note


def write_report(job, command: str | None = None) -> Path:
    """Write <out>/report/report.md and its plots; returns the report's path."""
    cfg = job.config
    rdir = job.out / "report"
    rdir.mkdir(parents=True, exist_ok=True)
    rows = _run_rows(job)
    demos = _read_json(job.demos_dir / "demos.json") or {}
    conv = _read_json(job.dataset.with_suffix(".summary.json")) or {}
    logs = {m: read_train_log(job.train_dir(m)) for m in cfg.training.methods}
    machine = machine_info()
    command = command or " ".join(shlex.quote(a) for a in [Path(sys.argv[0]).name, *sys.argv[1:]])
    lines: list[str] = []
    add = lines.append
    observation = observation_note(cfg.spec)

    add(f"# Main job report: `{cfg.name}`")
    add("")
    add(f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} by `{command}` in `{job.out}`.")
    add(f"Machine: {machine['cpu']}, {machine['cores']} cores, load average {machine['load_average']} at report "
        f"time; commit {machine['git']['commit']}{' (uncommitted changes)' if machine['git']['dirty'] else ''}"
        f"{_evaluation_commits_note(rows, machine['git'])}.")
    add("Versions: " + ", ".join(f"{k} {v}" for k, v in machine["versions"].items()) + ".")
    add("")

    # ------------------------------------------------------------------ headline
    head = next((r for r in rows if (r["method"], r["nfe"]) == tuple(cfg.headline) and not r["run"].sampler), None)
    if head is not None:
        ok = head["success_rate"] >= cfg.target_success
        lo, hi = head["ci"]
        add(f"**{METHOD_LABELS[head['method']]} at {head['nfe']} NFE: {head['successes']}/{head['episodes']} "
            f"held-out episodes succeeded ({_pct(head['success_rate'])}, 95% interval {_pct(lo)}-{_pct(hi)}); "
            f"target >= {_pct(cfg.target_success)}: {'met' if ok else 'NOT met'}.**")
        one = [r for r in rows if r["nfe"] == 1 and r["method"] in ("temporal", STUDENT_SERIES)]
        if one:
            add("At 1 NFE (target >= " + _pct(cfg.target_success_1nfe) + "): " + "; ".join(
                f"{SERIES_LABELS[r['method']]} {r['successes']}/{r['episodes']} ({_pct(r['success_rate'])}, "
                f"{_pct(r['ci'][0])}-{_pct(r['ci'][1])}): "
                f"{'met' if r['success_rate'] >= cfg.target_success_1nfe else 'not met'}" for r in one)
                + (". The student is the same network fine-tuned on its own closed-loop states (below)."
                   if any(r["method"] == STUDENT_SERIES for r in one) else "."))
        add(f"Observation: {observation}.")
        if cfg.name == "quick":
            add("")
            add("This is the `--quick` variant (a few demos, a few training steps): it checks that the pipeline "
                "runs end to end; its success rates mean nothing.")
        add("")

    # ------------------------------------------------------------------ what was run
    add("## What was run")
    add("")
    skipped = demos.get("skipped", [])
    add(f"- **Task**: `{cfg.sim.task}` on the simulated cell (lift < place < hang; `--task`).")
    add(f"- **Observation**: {observation}.")
    add(f"- **Demos**: {demos.get('written', '?')} scripted-teleoperator demos, style `{cfg.demos.style}`, scene "
        f"seeds {demos.get('first_seed', cfg.demos.seed)}.. ({len(skipped)} unsuccessful attempts skipped), "
        f"{_fmt(demos.get('sim_s'), 0)} s simulated; ROS 2 bags (MCAP) in `demos/`{_operator_changes(cfg.demos)}.")
    totals = conv.get("totals", {})
    add(f"- **Dataset**: `data/demos.hdf5`, {totals.get('demos', '?')} demos, {totals.get('ticks', '?')} ticks on "
        f"the {cfg.spec} spec's policy grid ({observation_kind(cfg.spec)}; tools/convert_bags.py).")
    t = cfg.training
    for m in t.methods:
        meta = _latest_meta(job.train_dir(m))
        params = (meta or {}).get("parameter_counts", {})
        rows_m = logs.get(m) or []
        last = rows_m[-1] if rows_m else {}
        val = next((r["val_loss"] for r in reversed(rows_m) if r.get("val_loss")), None)
        add(f"- **Training {METHOD_LABELS[m]}** (`train/{m}`): preset `{t.preset}`, "
            f"{_fmt(params.get('total', 0) / 1e6 if params else None, 2)}M parameters, {t.steps_for(m)} steps of batch "
            f"{t.batch_size}, seed {t.seed}, overrides {t.overrides(m) or 'none'}; final train loss "
            f"{_fmt(_float(last.get('loss')), 4)}, validation loss {_fmt(_float(val), 4)}.")
    lines += student_lines(job)
    e = cfg.eval
    seeds = rows[0]["seeds"] if rows else {}
    add(f"- **Closed-loop evaluation** (tools/evaluate.py): policy core + bridge core (POLICY, chunk executor) + "
        f"simulated cell in lockstep; held-out scene seeds from {e.seed} (demo seeds "
        f"{demos.get('first_seed', cfg.demos.seed)}..; overlap refused, {seeds.get('demo_seeds_known', '?')} demo "
        f"seeds traced); replan `{e.replan}` (the policy node's schedule, serve/replan.py; K from the checkpoint), "
        f"backend `{e.backend}` ({'the node default' if e.backend == DEPLOYED_BACKEND else 'not the node default'}"
        f"), latency `{e.latency}` "
        f"(chunks reach the bridge after the measured {'CPU' if e.latency == 'cpu' else e.latency} time of "
        f"their tick), episodes end {e.success_hold_s} s after the task's success test holds or at "
        f"{e.max_episode_s} s; bridge "
        f"stale-chunk timeout {e.resolved_chunk_timeout_s(cfg.executor.chunk_timeout_s)} s, HOLD "
        f"{cfg.executor.used_up_grace_s} s after the executed rows run out without a successor; chunk executor kp "
        f"{'/'.join(f'{k:g}' for k in cfg.executor.kp)}, torque clamp "
        f"{'/'.join(f'{k:g}' for k in cfg.executor.torque_cap_nm)} N m, {_tracking_law(cfg.executor)} "
        f"(`bridge_config.yaml`).")
    add("")

    # ------------------------------------------------------------------ success
    add("## Success")
    add("")
    add(f"Every row: task `{cfg.sim.task}`, observation {observation}.")
    add("")
    # The phases of the task the evaluations ran (eval.json `phases`; reports from before the ladder: hang's).
    phases = list((rows[0]["eval"].get("phases") if rows else None) or PHASES)[1:]
    add("| method | NFE | sampler | episodes | success (95% interval) | " + " | ".join(phases) + " | "
        "time to success [s] | chunks rejected |")
    add("|---|---|---|---|---|" + "---|" * len(phases) + "---|---|")
    for r in rows:
        p = r["phases"]
        lo, hi = r["ci"]
        add(f"| {SERIES_LABELS[r['method']]} | {r['nfe']} | {r['sampler']} | {r['episodes']} | "
            f"{_pct(r['success_rate'])} ({_pct(lo)}-{_pct(hi)}) | "
            + " | ".join(_pct(p.get(ph)) for ph in phases) + f" | {_fmt(r['tts'], 1)} | "
            f"{r['rejected']}/{r['chunks']} |")
    add("")
    note = episode_count_note(rows, cfg)
    if note:
        add(note)
        add("")
    replay = _read_json(job.replay_dir / "eval.json") if cfg.replay_episodes else None
    if replay is not None:
        s = replay["summary"]
        lo, hi = s["success_ci95"]
        p = s["phase_reached_rate"]
        last = (replay.get("phases") or PHASES)[-1]
        add(f"**Ceiling**: the demos themselves, replayed as chunks through the same scheduler, bridge executor "
            f"(POLICY gains and clamps) and cell on their own scenes (`eval/demo_replay`, `tools/evaluate.py "
            f"--replay-demos`): {s['successes']}/{s['episodes']} succeeded ({_pct(s['success_rate'])}, 95% interval "
            f"{_pct(lo)}-{_pct(hi)}); grasped {_pct(p.get('grasped'))}, {last} {_pct(p.get(last))}. A policy that "
            "imitated the demos perfectly would score this; what it loses is lost in execution, not in learning."
            + (f" It is below the target of {_pct(cfg.target_success)}." if s["success_rate"] < cfg.target_success
               else ""))
        add("")
    lines += over_ros_lines(job, rows)
    if rows:
        plot_success_vs_nfe(rows, rdir / "success_vs_nfe.png")
        add("![success vs NFE](success_vs_nfe.png)")
        add("")

    lines += other_rungs(cfg)

    # ------------------------------------------------------------------ transport
    add("## Transport cost and straightness")
    add("")
    add("Per generated chunk, over its integration trajectory x_0..x_N (method.md): end-effector transport cost J "
        "(Eq. 7, r = 0.1 m, summed over the 16 chunk steps) and straightness J / chord (Eq. 8), and the same path "
        "length in normalized joint space; means over every chunk of the evaluation.")
    add("")
    add("| method | NFE | sampler | transport EE | straightness EE | transport joint (normalized) | "
        "straightness joint |")
    add("|---|---|---|---|---|---|---|")
    for r in rows:
        add(f"| {SERIES_LABELS[r['method']]} | {r['nfe']} | {r['sampler']} | {_fmt(r['transport'], 2)} | "
            f"{_fmt(r['straight'], 3)} | {_fmt(r['transport_j'], 1)} | {_fmt(r['straight_j'], 3)} |")
    add("")

    # ------------------------------------------------------------------ latency
    add("## Latency")
    add("")
    add("Per policy step (observation build + inference, one torch thread), measured in the evaluation on this "
        "machine; `delay` is observation stamp -> chunk handed to the bridge in simulated time (what the executor "
        "saw).")
    add("")
    add("| method | NFE | sampler | steps | wall median / p95 [ms] | CPU median / p95 [ms] | delay median [ms] |")
    add("|---|---|---|---|---|---|---|")
    for r in rows:
        add(f"| {SERIES_LABELS[r['method']]} | {r['nfe']} | {r['sampler']} | {r['lat']['count']} | "
            f"{_fmt(r['lat']['median'], 1)} / {_fmt(r['lat']['p95'], 1)} | {_fmt(r['lat_cpu']['median'], 1)} / "
            f"{_fmt(r['lat_cpu']['p95'], 1)} | {_fmt(r['delay']['median'], 1)} |")
    add("")

    # ------------------------------------------------------------------ training
    if any(logs.values()):
        plot_losses({m: v for m, v in logs.items() if v}, rdir / "loss_curves.png")
        add("## Training")
        add("")
        add("![loss curves](loss_curves.png)")
        add("")

    # ------------------------------------------------------------------ frames
    sheet_row = next((r for r in rows if r["run"].contact_sheet and (r["dir"] / "contact_sheet.png").is_file()), None)
    if sheet_row is not None:
        shutil.copyfile(sheet_row["dir"] / "contact_sheet.png", rdir / "contact_sheet.png")
        add("## Camera frames")
        add("")
        add(f"Both cameras at native size during episode 0 of `{sheet_row['name']}` (what the policy saw, before "
            f"its resize):")
        add("")
        add("![contact sheet](contact_sheet.png)")
        add("")
        videos = []
        for r in rows:
            for ep in r["eval"].get("episodes", []):
                rel = _video_in_run(job, r, ep.get("video"))
                if rel is not None:
                    outcome = "success" if ep["success"] else f"failure (phase reached: {ep['phase']})"
                    videos.append(f"`{rel}` ({r['name']}, episode {ep['index']}, seed {ep['seed']}: {outcome})")
        if videos:
            add("Videos (both cameras side by side, simulated time and task phase in the corner):")
            add("")
            add("\n".join(f"- {v}" for v in videos))
            add("")

    # ------------------------------------------------------------------ timings
    add("## Stage timings")
    add("")
    add("Wall time, CPU time (user + system of the stage's processes) and peak memory (the largest resident set "
        f"of the stage's process tree) as measured when each stage ran; stages run side by side on {cfg.cores} "
        f"cores (a training on {min(cfg.training.threads, cfg.cores)}, the demos on "
        f"{min(cfg.demos.workers, cfg.cores)}, every other stage on one). On a machine shared with other work, "
        "wall time exceeds CPU time / cores.")
    add("")
    add("| stage | wall [s] | CPU [s] | peak memory [MB] |")
    add("|---|---|---|---|")
    stages = _stage_rows(job)
    for name, wall, cpu, rss in stages:
        add(f"| {name} | {wall:.1f} | {cpu:.1f} | {_fmt(rss, 0)} |")
    peak = max((s[3] for s in stages if s[3]), default=None)
    add(f"| **sum** (peak: max) | {sum(s[1] for s in stages):.1f} | {sum(s[2] for s in stages):.1f} | "
        f"{_fmt(peak, 0)} |")
    timings = _read_json(job.out / "timings.json") or {}
    inv = timings.get("invocations", [])
    if inv:
        add("")
        add("Invocations of the main job in this folder (wall time from start to the last stage, the report "
            "excluded): " + "; ".join(f"{i['started_utc']}: {i['wall_s']:.0f} s, {len(i['jobs'])} stages run, "
                                      f"{len(i['skipped'])} skipped" for i in inv) + ".")
    disk = disk_usage(job.out)
    if disk:
        add("")
        add("Disk: " + "; ".join(disk) + ".")
    add("")
    add("## Reproduce")
    add("")
    add("```bash")
    add(command)
    add("```")
    add("")
    add("Configuration: `main_job.yaml`; per-stage commands: `stages/*.json` (`info.command`); logs: `logs/`.")
    add("")
    path = rdir / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def _tree_bytes(folder: Path) -> int:
    """Bytes of the regular files under `folder` (0 where it does not exist)."""
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file() and not f.is_symlink())


def disk_usage(out: Path) -> list[str]:
    """What the job keeps on disk, per folder: the bags (and per demo), the dataset, the training runs."""
    parts = []
    bags = _tree_bytes(out / "demos")
    if bags:
        demos = sum(1 for d in (out / "demos").glob("demo_*") if d.is_dir())
        per = f", {bags / demos / 1e6:.1f} MB per demo" if demos else ""
        parts.append(f"bags `demos/` {bags / 1e6:.1f} MB ({demos} demos{per})")
    folders = (("data", "dataset `data/`"), ("train", "checkpoints `train/`"), ("eval", "evaluations `eval/`"))
    for name, label in folders:
        size = _tree_bytes(out / name)
        if size:
            parts.append(f"{label} {size / 1e6:.1f} MB")
    return parts


def student_lines(job) -> list[str]:
    """The "what was run" line of the one-step student: its rounds, rollout success and data, from rounds.jsonl."""
    from tp_policy_node.train.on_policy import read_rounds  # imports torch: the report module itself does not

    st = job.config.student
    rounds = read_rounds(job.student_dir) if st is not None else []
    if not rounds:
        return []
    per_round = "; ".join(
        f"round {r['round']}: rollouts {r['rollout_successes']}/{r['rollout_episodes']} (seeds "
        f"{r['rollout_seeds'][0]}-{r['rollout_seeds'][1]}), {r['observations']} observations, loss "
        f"{r['loss_first']:.4f} -> {r['loss_last']:.4f}, {r['rollout_s'] + r['label_s'] + r['train_s']:.0f} s"
        for r in rounds)
    return [f"- **One-step student** (`train/temporal_student`, tools/distill_on_policy.py): Temporal Policy "
            f"fine-tuned on its own closed-loop states at 1 NFE, labelled by its 10-NFE ODE (on-policy "
            f"distillation, DAgger with the policy as its own expert; beyond the paper); {len(rounds)} rounds of "
            f"{st.rollout_episodes} rollouts and {st.steps} steps; {per_round}. Its rollout scenes are neither "
            "demo nor held-out scenes (evaluations there are refused)."]


def over_ros_lines(job, rows: list[dict]) -> list[str]:
    """The headline policy over the real ROS 2 graph (eval/over_ros, tools/ros_evaluate.py) beside its lockstep row
    on the same scenes, or why it was not run."""
    cfg = job.config
    method, nfe = cfg.headline
    report = _read_json(job.ros_dir / "eval.json")
    if report is None:
        why = getattr(job, "ros_skipped", None) or "no eval/over_ros/eval.json"
        return [f"**Over ROS**: not run in this job ({why}); `python tools/ros_evaluate.py --ckpt "
                f"{job.train_dir(method)} --episodes 20 --out {job.ros_dir}` measures it where ROS 2 Jazzy is "
                "sourced.", ""]
    s = report["summary"]
    lo, hi = s["success_ci95"]
    head = next((r for r in rows if r["method"] == method and r["nfe"] == nfe and not r.get("student")), None)
    beside = ""
    if head is not None:
        beside = (f"; the lockstep evaluation of the same checkpoint: {_pct(head['success_rate'])} "
                  f"({_pct(head['ci'][0])}-{_pct(head['ci'][1])}) over its {head['episodes']} episodes")
    delay = s["delivery_delay_ms"]
    return [f"**Over ROS** (`eval/over_ros`, tools/ros_evaluate.py: sim_cell + bridge + the `policy` node as "
            f"`ros2 launch` starts them, on sim time, the node's default schedule and backend, judged by the cell's "
            f"/sim/task_status): {SERIES_LABELS[method]} at {nfe} NFE {s['successes']}/{s['episodes']} "
            f"({_pct(s['success_rate'])}, 95% interval {_pct(lo)}-{_pct(hi)}){beside}; observation-to-chunk delay "
            f"median {_fmt(delay['median'], 1)} ms over ROS.", ""]


def other_rungs(cfg) -> list[str]:
    """The report's "other rungs" section: for every other task of the ladder and every observation it was measured
    with, the project's newest measurement: a row of the current results (`<study_results>/status.yaml`, the
    README's status) or the last study's Table 1 (`<study_results>/<study>/table1.json`), whichever is newer, dated
    and with its budget; a rung with neither says so."""
    from tp_policy_node.pipeline.status import load_status
    from tp_wam_bridge.sim.config import TASKS

    out = ["## The other rungs (the project's newest measurements)", ""]
    root = Path(cfg.study_results)
    groups: dict[tuple[str, str], list[tuple[str, str, object]]] = {}  # (task, spec) -> [(date, kind, record)]
    for path in sorted(root.glob("*/table1.json")):
        rec = _read_json(path)
        if rec and rec.get("rows") and rec.get("task") != cfg.sim.task:
            groups.setdefault((rec["task"], rec.get("spec", "")), []).append((rec["date_utc"][:10], "study",
                                                                              (path, rec)))
    status_path = root / "status.yaml"
    try:
        rows = load_status(status_path) if status_path.is_file() else ()
    except ConfigError as exc:
        rows = ()
        out += [f"({status_path} could not be read: {exc})", ""]
    for row in rows:
        if row.task != cfg.sim.task and row.episodes is not None:
            groups.setdefault((row.task, row.spec), []).append((row.date, "status", row))
    study_rows, status_rows = [], []
    for key in sorted(groups):
        newest = max(date for date, _, _ in groups[key])
        for date, kind, rec in groups[key]:
            if date == newest:
                (status_rows if kind == "status" else study_rows).append(rec)
    measured = {task for task, _ in groups}
    missing = [t for t in TASKS if t != cfg.sim.task and t not in measured]
    out.append(f"Not this job's runs: for each other rung and observation the newest measurement on record in "
               f"`{cfg.study_results}`, with its own budget.")
    out.append("")
    if status_rows:
        out += ["| task | observation | method | NFE | measured | success (95 % interval) | note | budget | date | "
                "reproduce |", "|---|---|---|---|---|---|---|---|---|---|"]
        for r in status_rows:
            out.append(f"| `{r.task}` | {r.observation} | {r.method} | {r.nfe if r.nfe is not None else '-'} | "
                       f"{r.path} | {r.success()} | {r.note} | {r.budget} | {r.date} | {r.reproduce} |")
        out.append("")
    if study_rows:
        out += ["Table 1 of a study (Max / Average: success over the study's last checkpoints, mean +- std over "
                "its seeds):", "",
                "| task | observation | demos | method | NFE | Max success | Average success | grasped | seeds x "
                "checkpoints x episodes | budget | measured |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for _path, rec in study_rows:
            for r in rec["rows"]:
                out.append(
                    f"| `{rec['task']}` | {observation_kind(rec.get('spec', ''))} | {rec['demos']} {r['style']} | "
                    f"{METHOD_LABELS[r['method']]} | {r['nfe']} | {100 * r['max_mean']:.0f} +- "
                    f"{100 * r['max_std']:.0f} % | {100 * r['average_mean']:.0f} +- {100 * r['average_std']:.0f} % | "
                    f"{100 * r['grasped']:.0f} % | {r['seeds']} x {r['checkpoints']} x {r['episodes_per_evaluation']} "
                    f"| preset `{rec['preset']}`, {r.get('steps', rec['steps'])} x {rec['batch_size']} | "
                    f"{rec['date_utc']} |")
        out.append("")
        for path, rec in study_rows:
            reduced = f" Reduced protocol: {'; '.join(rec['reduced'])}." if rec.get("reduced") else ""
            out.append(f"- `{rec['task']}`: `{rec['command']}` ({rec['date_utc']}, `{path}`).{reduced}")
        out.append("")
    for task in missing:
        out += [f"- `{task}`: no measurement on record in `{cfg.study_results}`.", ""]
    return out


def _float(x):
    try:
        return float(x)
    except (TypeError, ValueError):
        return None


def _latest_meta(run_dir: Path) -> dict | None:
    latest = run_dir / "checkpoints" / "LATEST"
    try:
        name = latest.read_text().strip()
    except OSError:
        return None
    return _read_json(run_dir / "checkpoints" / name / "policy.json")


def _tracking_law(executor) -> str:
    """What the executor adds to its PD (issue 14), in words."""
    parts = []
    if any(executor.ki):
        parts.append(f"integral ki {'/'.join(f'{k:g}' for k in executor.ki)} (bound "
                     f"{'/'.join(f'{k:g}' for k in executor.integral_limit_nm)} N m)")
    if any(executor.friction_coulomb_nm) or any(executor.friction_viscous_nm_s):
        parts.append("friction feed-forward")
    if executor.inertia_feedforward:
        parts.append("inertia feed-forward")
    return "with " + ", ".join(parts) if parts else "PD only"
