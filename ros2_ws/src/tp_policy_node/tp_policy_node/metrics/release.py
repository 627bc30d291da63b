"""Does the policy commit to letting go? Offline, before each held-out demo's release.

The demos open the hand at a random moment after the mug is set down (the operator's pause), so a policy that
cannot tell from its observation that the moment has come blends "open" with "wait": a chunk whose hand
velocity is a small fraction of the button's, which opens the fingers too slowly while the arm already backs
away (docs/results.md, cameras-only `place`). For each demo, at the `before_ticks` ticks before its first
opening after the grasp (the history holds no opening yet), the policy acts on the recorded observation; a
chunk commits when one of its executed rows commands opening faster than `open_below`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tp_policy_node.data.dataset_file import DemoArrays
from tp_policy_node.data.windows import observation_at


def release_tick(grasp_velocity: np.ndarray, threshold: float = 0.5) -> int | None:
    """The first tick the hand opens (velocity < -threshold) after it first closed (> threshold); None if never."""
    closing = np.flatnonzero(grasp_velocity > threshold)
    if not len(closing):
        return None
    opening = np.flatnonzero(grasp_velocity[closing[0]:] < -threshold)
    return int(closing[0] + opening[0]) if len(opening) else None


def release_commitment(policy, demos: Sequence[DemoArrays], column: str = "bhand_grasp_vel", before_ticks: int = 12,
                       open_below: float = -0.75, nfe: int | None = None) -> dict:
    """Per offset before the release (-before_ticks .. -1): the share of the demos' chunks that commit to opening
    and the mean of their fastest executed opening row [rad/s]; per demo its release tick and those values."""
    layout = policy.layout
    names = list(layout.state_names)
    if column not in names:
        raise ValueError(f"release commitment: {column!r} is not a state column ({names})")
    col = names.index(column)
    executed = policy.execution_rows()
    per_demo, rows = [], []
    for demo in demos:
        r = release_tick(demo.state(layout.state_keys)[:, col])
        if r is None or r - before_ticks < 0:
            continue
        fastest = []
        for t in range(r - before_ticks, r):
            chunk = policy.act(observation_at(demo, t, layout), nfe=nfe).positions[:, col]
            fastest.append(float(chunk[executed].min()))
        per_demo.append({"demo": demo.name, "release_tick": r, "fastest_open_rad_s": fastest})
        rows.append(fastest)
    if not rows:
        return {"demos": 0, "note": f"no demo opens the hand after closing it with {before_ticks} ticks before"}
    arr = np.array(rows)
    return {
        "demos": len(rows),
        "column": column,
        "open_below_rad_s": open_below,
        "offsets": list(range(-before_ticks, 0)),
        "share_committed": [float(x) for x in (arr < open_below).mean(axis=0)],
        "mean_fastest_open_rad_s": [float(x) for x in arr.mean(axis=0)],
        "committed_overall": float((arr < open_below).mean()),
        "per_demo": per_demo,
    }
