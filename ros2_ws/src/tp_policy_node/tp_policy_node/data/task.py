"""Which task of the simulated cell's ladder (lift, place, hang) a bag, a dataset and a checkpoint are of.

The chain: the simulated cell writes its task into every demo bag's metadata (metadata.yaml custom_data
`tp.task`, shown by `ros2 bag info`) and into the demo's JSON record beside it; the converter copies it into each
demo's provenance and into the dataset's attrs (`task`), refusing a dataset whose demos mix tasks; the trainer
records it in the checkpoint (policy.json `task`); evaluation refuses a checkpoint on a task it was not trained on.

A simulated bag from before the ladder (a JSON record beside it, no task in it) is a `hang` demo: that was the only
task. A bag with neither (a real recording) has an unknown task (None): nothing is refused for it, and the
reports say the task is unknown.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import yaml

from tp_wam_bridge.sim.config import DEFAULT_TASK

BAG_TASK_KEY = "tp.task"  # rosbag2 metadata custom_data key


class TaskMismatchError(ValueError):
    """Data or a checkpoint of one task used with another."""


def bag_task(bag_path: str | Path) -> str | None:
    """The task a bag was recorded on: its metadata's custom_data, else its JSON record; None: unknown."""
    bag = Path(bag_path)
    meta = bag / "metadata.yaml"
    if meta.is_file():
        try:
            info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information") or {}
        except (OSError, yaml.YAMLError):
            info = {}
        task = (info.get("custom_data") or {}).get(BAG_TASK_KEY)
        if task:
            return str(task)
    record = bag.with_name(bag.name + ".json")
    if record.is_file():
        try:
            data = json.loads(record.read_text())
        except (OSError, json.JSONDecodeError):
            return None
        return str(data.get("task") or DEFAULT_TASK)  # a simulated demo from before the ladder: hang
    return None


def common_task(demos: Iterable[tuple[str, dict]], where: str) -> str | None:
    """The one task of (demo name, provenance) records; TaskMismatchError naming two demos that differ.

    Demos of an unknown task (None) do not conflict with anything."""
    first: tuple[str, str, object] | None = None
    for name, prov in demos:
        task = prov.get("task")
        if task is None:
            continue
        if first is None:
            first = (name, task, prov.get("source_bag"))
        elif task != first[1]:
            raise TaskMismatchError(
                f"{where}: demos of different tasks: {first[0]} is {first[1]!r} (bag {first[2]}), {name} is "
                f"{task!r} (bag {prov.get('source_bag')}); a dataset holds one task: convert the bags of each task "
                "into their own dataset")
    return None if first is None else first[1]


def dataset_task(ds, names: list[str] | None = None) -> str | None:
    """The task of a DatasetFile's demos (all, or those named); TaskMismatchError if they mix tasks."""
    records = []
    for n in names if names is not None else ds.demo_names:
        prov = dict(ds.load_demo(n, keys=()).provenance)
        if "task" not in prov and prov.get("source_bag"):
            # Converted before the ladder: the demo's bag (its JSON record) says; a simulated one is `hang`.
            prov["task"] = bag_task(prov["source_bag"])
        records.append((n, prov))
    return common_task(records, str(ds.path))


def checkpoint_task(meta: dict) -> str | None:
    """The task a checkpoint was trained on (policy.json). A checkpoint from before the ladder is `hang`."""
    if "task" not in meta:
        return DEFAULT_TASK
    return meta["task"]


def check_task(trained: str | None, evaluated: str, what: str) -> list[str]:
    """Refuse (TaskMismatchError naming both) evaluating `what`, of task `trained`, on task `evaluated`.

    Returns notes for the report (an unknown trained task is evaluated, and said so)."""
    if trained is None:
        return [f"{what} has no task record (real recordings?): evaluated on {evaluated!r} unchecked"]
    if trained != evaluated:
        raise TaskMismatchError(
            f"{what} is of task {trained!r} (its demos'), the simulated cell runs task {evaluated!r}: evaluate "
            f"it with --task {trained} (or train on {evaluated!r} demos)")
    return []
