"""Where the product stands: one list of the current results, rendered into the README and docs/results.md.

`docs/results/status.yaml` holds one row per current result (task, observation, method, NFE, the path it was
measured on: lockstep or over ROS), with its count, date, machine, budget and the command that reproduces it, and
rows for what does not work yet. The README's status table and docs/results.md's current table are this file
rendered (`python tools/status_table.py --write`); a test renders it again and compares, so the two cannot
drift apart, and the main job's report takes its "other rungs" from it (newest first, beside the studies' tables).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from tp_policy_node.evaluation.runner import wilson_interval
from tp_wam_bridge.config_io import ConfigError, from_dict, read_mapping

BEGIN = "<!-- status table: rendered from docs/results/status.yaml by tools/status_table.py --write -->"
END = "<!-- end of status table -->"
PATHS = ("lockstep", "over ROS")
OBSERVATIONS = {"cell_sim_privileged": "privileged", "cell_sim_privileged_relative": "privileged, relative",
                "cell_sim": "cameras", "cell_sim_jpeg_held": "cameras",
                # docs/results/cameras/cell_sim_privileged_held.yaml: the camera cell's layout, the scene state for eyes
                "cell_sim_privileged_held": "privileged"}


@dataclass(frozen=True)
class StatusRow:
    task: str
    spec: str  # the cell spec: what the policy observes
    method: str  # e.g. "TP", "TP one-step student", "CFM", "DP (DDPM)", "demos replayed"
    nfe: int | None
    path: str  # lockstep (policy + bridge core + simulator, one process) | over ROS (the nodes: tools/ros_evaluate.py)
    successes: int | None  # None: not measured
    episodes: int | None
    date: str  # YYYY-MM-DD
    machine: str
    budget: str  # demos and training, e.g. "100 demos, 3000 x 256"
    reproduce: str  # the command or config
    note: str = ""  # e.g. "3 seeds x 30 scenes", "hung (grasped 79/90)"

    def validate(self) -> None:
        if self.path not in PATHS:
            raise ConfigError("path", f"{self.path!r} is not one of {list(PATHS)}")
        if (self.successes is None) != (self.episodes is None):
            raise ConfigError("successes", "give both successes and episodes, or neither (not measured)")
        if self.episodes is not None and not (self.episodes >= 1 and 0 <= self.successes <= self.episodes):
            raise ConfigError("successes", f"{self.successes} of {self.episodes} episodes")
        if len(self.date) != 10 or self.date[4] != "-" or self.date[7] != "-":
            raise ConfigError("date", f"{self.date!r} is not YYYY-MM-DD")

    @property
    def observation(self) -> str:
        return OBSERVATIONS.get(self.spec, self.spec)

    def success(self) -> str:
        if self.episodes is None:
            return "not measured"
        lo, hi = wilson_interval(self.successes, self.episodes)
        rate = 100 * self.successes / self.episodes
        return f"{self.successes}/{self.episodes} = {rate:.0f} % ({100 * lo:.0f}-{100 * hi:.0f} %)"


@dataclass(frozen=True)
class Status:
    rows: tuple[StatusRow, ...]


def load_status(path: str | Path) -> tuple[StatusRow, ...]:
    status = from_dict(Status, read_mapping(path), source=str(path))
    for i, row in enumerate(status.rows):
        try:
            row.validate()
        except ConfigError as exc:
            raise ConfigError(f"rows[{i}]", str(exc)) from None
    return status.rows


def render_table(rows: tuple[StatusRow, ...]) -> str:
    """The status table in markdown, between its markers."""
    lines = [BEGIN, "",
             "| task | observation | method | NFE | measured | success (95 % interval) | note | date | machine | "
             "budget | reproduce |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        nfe = r.nfe if r.nfe is not None else "-"
        lines.append(f"| `{r.task}` | {r.observation} | {r.method} | {nfe} | {r.path} | {r.success()} | {r.note} | "
                     f"{r.date} | {r.machine} | {r.budget} | {r.reproduce} |")
    return "\n".join([*lines, "", END])


def rendered_in(text: str) -> str | None:
    """The status table block of a document (markers included), None when it has none."""
    i, j = text.find(BEGIN), text.find(END)
    return None if i < 0 or j < i else text[i: j + len(END)]


def write_into(path: Path, rows: tuple[StatusRow, ...]) -> bool:
    """Replace a document's status block by the rendering of `rows`; True when it changed."""
    text = path.read_text()
    block = rendered_in(text)
    if block is None:
        raise ConfigError(str(path), f"no status block ({BEGIN!r} ... {END!r}) to write into")
    new = text.replace(block, render_table(rows))
    if new != text:
        path.write_text(new)
    return new != text
