"""Temporal windows on the policy grid, exactly as method.md fixes them.

For a tick t of a demo with T ticks, H = horizon, o = overlap, d = H - o, To = obs window, K = execute:
- source   x0 = s[t-H+1 .. t]         (the last H states, newest last)
- target   x1 = s[t-H+1+d .. t+d] = s[t-o+1 .. t+d]   (x1[0:o] re-predicts the last o known states)
- obs      c  = obs[t-To+1 .. t]
- executed x1[o .. o+K-1] = s[t+1 .. t+K]
Indices outside [0, T-1] repeat the first / last state (edge padding, as Diffusion Policy does). A tick is a
training sample only if its source needs at most `max_pad_before` repeated states and its target at most
`max_pad_after` (config values in the cell spec's WindowSpec).

`observation_at` cuts the very same windows for one tick into an `Observation`, so offline evaluation, the
train/serve consistency test and training share one windowing.
"""

from __future__ import annotations

import numpy as np

from tp_policy_node.data.dataset_file import DemoArrays
from tp_policy_node.data.layout import DataLayout, as_layout
from tp_policy_node.data.observation import Observation
from tp_wam_bridge.cell_spec import CellSpec, WindowSpec


def source_indices(t: int, num_ticks: int, w: WindowSpec) -> np.ndarray:
    """Row indices of x0 = s[t-H+1 .. t], clipped to the demo (edge padding)."""
    return np.clip(np.arange(t - w.horizon + 1, t + 1), 0, num_ticks - 1)


def target_indices(t: int, num_ticks: int, w: WindowSpec) -> np.ndarray:
    """Row indices of x1 = s[t-H+1+d .. t+d], clipped to the demo (edge padding)."""
    d = w.shift
    return np.clip(np.arange(t - w.horizon + 1 + d, t + d + 1), 0, num_ticks - 1)


def obs_indices(t: int, num_ticks: int, w: WindowSpec) -> np.ndarray:
    """Row indices of the observation window obs[t-To+1 .. t], clipped to the demo."""
    return np.clip(np.arange(t - w.obs_window + 1, t + 1), 0, num_ticks - 1)


def execution_slice(w: WindowSpec) -> slice:
    """The rows of x1 a receding-horizon controller executes: x1[o .. o+K-1] = s[t+1 .. t+K]."""
    return slice(w.overlap, w.overlap + w.execute)


def sample_ticks(num_ticks: int, w: WindowSpec) -> np.ndarray:
    """The ticks t of a demo that make training samples under the padding limits."""
    first = max(0, w.horizon - 1 - w.max_pad_before)
    last = min(num_ticks - 1, num_ticks - 1 - w.shift + w.max_pad_after)
    if last < first:
        return np.zeros(0, dtype=np.int64)
    return np.arange(first, last + 1, dtype=np.int64)


def demo_state(demo: DemoArrays, layout: DataLayout) -> np.ndarray:
    """s_t (T, D) of a demo, checked finite."""
    s = demo.state(layout.state_keys)
    check_finite(s, f"{demo.name} state {list(layout.state_keys)}")
    return s


def demo_low_dim(demo: DemoArrays, layout: DataLayout) -> np.ndarray:
    """The low-dim conditioning (T, L) of a demo (L may be 0), checked finite."""
    if not layout.low_dim_keys:
        return np.zeros((len(demo), 0))
    c = demo.state(layout.low_dim_keys)
    check_finite(c, f"{demo.name} low-dim {list(layout.low_dim_keys)}")
    return c


def check_finite(arr: np.ndarray, what: str) -> None:
    """Refuse NaN/Inf, naming the rows (training data must never carry them into a loss)."""
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = sorted({int(i) for i in np.argwhere(bad)[:, 0]})
        shown = rows[:10] + (["..."] if len(rows) > 10 else [])
        raise ValueError(f"{what} holds NaN or Inf in rows {shown}")


def observation_at(demo: DemoArrays, t_index: int, spec_or_layout: CellSpec | DataLayout) -> Observation:
    """The policy's input at tick t of a recorded demo, with the training windows' edge padding."""
    layout = as_layout(spec_or_layout)
    n = len(demo)
    if not 0 <= t_index < n:
        raise IndexError(f"{demo.name}: tick {t_index} outside the demo's {n} ticks")
    w = layout.windows
    state = demo.state(layout.state_keys)
    low = demo.state(layout.low_dim_keys) if layout.low_dim_keys else np.zeros((n, 0))
    oi = obs_indices(t_index, n, w)
    images = {}
    for cam in layout.cameras:
        if cam.obs_key not in demo.obs:
            raise KeyError(f"{demo.name} has no image stream {cam.obs_key!r} for camera {cam.name!r}")
        images[cam.name] = np.ascontiguousarray(demo.obs[cam.obs_key][oi])
    if demo.timestamps_s is not None:
        stamp = float(demo.timestamps_s[t_index])
    else:
        stamp = t_index * layout.period_s
    return Observation(
        stamp_s=stamp,
        state_history=state[source_indices(t_index, n, w)].copy(),
        low_dim=low[oi].copy(),
        images=images,
    )


def target_at(demo: DemoArrays, t_index: int, spec_or_layout: CellSpec | DataLayout) -> np.ndarray:
    """The ground-truth target chunk x1 (H, D), un-normalized, at tick t of a demo."""
    layout = as_layout(spec_or_layout)
    state = demo.state(layout.state_keys)
    return state[target_indices(t_index, len(demo), layout.windows)].copy()
