"""Which scene seeds a checkpoint was trained on, so closed-loop evaluation only uses held-out scenes.

A simulated demo's scene is fixed by its episode seed (tools/sim_demos.py writes `demo_<seed>/` with
`demo_<seed>.json` beside it). The chain from a checkpoint back to its seeds: the checkpoint's record names its
dataset file and its training and validation demos; each demo's provenance names its source bag; the bag's
metadata JSON names the seed. Where a link is missing (dataset moved, bags deleted, a real recording), the seeds
are reported as unknown and evaluation relies on its separate seed range (config.HELD_OUT_SEED_BASE).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py


@dataclass(frozen=True)
class DemoSeeds:
    seeds: frozenset[int] = frozenset()
    unknown: tuple[str, ...] = ()  # demos whose seed could not be traced, with the reason
    source: str = ""  # the dataset file read

    @property
    def complete(self) -> bool:
        return bool(self.seeds) and not self.unknown


class HeldOutError(ValueError):
    """Evaluation seeds that are training scenes of the checkpoint."""


def _bag_seed(source_bag: str) -> int | None:
    bag = Path(source_bag)
    meta = bag.with_name(bag.name + ".json")
    if not meta.is_file():
        return None
    try:
        record = json.loads(meta.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    seed = record.get("seed")
    return int(seed) if isinstance(seed, int) else None


def provenance_seed(provenance: dict) -> int | None:
    """A demo's scene seed from its provenance record (through its source bag's metadata); None: untraceable."""
    bag = provenance.get("source_bag")
    return _bag_seed(bag) if bag else None


def dataset_seeds(path: str | Path, demos: list[str] | None = None) -> DemoSeeds:
    """Scene seeds of the demos of a dataset file (all demos, or those named)."""
    path = Path(path)
    if not path.is_file():
        return DemoSeeds(unknown=(f"dataset {path} not found",), source=str(path))
    seeds, unknown = set(), []
    try:
        with h5py.File(path, "r") as h5:
            data = h5.get("data")
            if data is None:
                return DemoSeeds(unknown=(f"{path} has no /data group",), source=str(path))
            for name in demos if demos is not None else list(data.keys()):
                group = data.get(name)
                if group is None:
                    unknown.append(f"{name}: not in {path}")
                    continue
                prov = json.loads(group.attrs.get("provenance", "{}"))
                seed = provenance_seed(prov)
                if seed is None:
                    unknown.append(f"{name}: no seed record beside its bag {prov.get('source_bag')!r}")
                else:
                    seeds.add(seed)
    except (OSError, json.JSONDecodeError) as exc:
        return DemoSeeds(unknown=(f"{path}: unreadable ({exc})",), source=str(path))
    return DemoSeeds(frozenset(seeds), tuple(unknown), str(path))


def checkpoint_demo_seeds(meta: dict) -> DemoSeeds:
    """Seeds of every scene a checkpoint saw: its demos (training and validation), from its policy.json record,
    and for an on-policy student (train/on_policy.py) the scenes of the rollouts it was trained on."""
    ds = meta.get("dataset") or {}
    path = ds.get("path")
    rollouts = frozenset(int(s) for s in (meta.get("distilled") or {}).get("rollout_seeds", []))
    if not path:
        return DemoSeeds(seeds=rollouts, unknown=("the checkpoint names no dataset",))
    names = list(ds.get("train_demos", [])) + list(ds.get("valid_demos", []))
    demos = dataset_seeds(path, names or None)
    return DemoSeeds(demos.seeds | rollouts, demos.unknown, demos.source)


@dataclass(frozen=True)
class SeedCheck:
    demo_seeds: DemoSeeds
    overlap: tuple[int, ...] = ()
    notes: tuple[str, ...] = field(default_factory=tuple)


def check_held_out(eval_seeds: list[int], demo_seeds: DemoSeeds, allow_overlap: bool = False) -> SeedCheck:
    """Refuse evaluation seeds that are demo seeds (HeldOutError naming them), unless allowed."""
    overlap = tuple(sorted(set(eval_seeds) & demo_seeds.seeds))
    notes = []
    if demo_seeds.unknown:
        notes.append(f"{len(demo_seeds.unknown)} demo seeds could not be traced (e.g. {demo_seeds.unknown[0]}); "
                     "held out by seed range only")
    if overlap and not allow_overlap:
        raise HeldOutError(
            f"evaluation seeds {list(overlap[:10])}{' ...' if len(overlap) > 10 else ''} are scenes the checkpoint "
            f"was trained or validated on (demos of {demo_seeds.source}, or an on-policy student's rollouts); "
            f"choose held-out seeds (e.g. --seed {max(demo_seeds.seeds) + 1} or the default range)"
        )
    if overlap:
        notes.append(f"evaluating on {len(overlap)} training scenes (allow_demo_seeds): not a held-out result")
    return SeedCheck(demo_seeds, overlap, tuple(notes))
