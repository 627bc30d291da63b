"""No train/serve skew: the same messages, pushed live or converted from the bag, give identical windows.

One bag (jittered 500 Hz joints, late camera frames, a follower gap that splits the demo) is converted; then
its messages are replayed in log order into a fresh Resampler the way the policy node receives them
(rosbags messages -> tp_wam_bridge.msgs.convert -> push_*), and at every dataset tick, as soon as it is ready,
the live observation must equal the training window cut from the dataset (edge padding: repeat the first
state, method.md).
"""

from __future__ import annotations

import numpy as np

from tp_policy_node.data.converter import convert_bags
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.resampler import NotReady, Resampler
from tp_policy_node.data.windows import observation_at


def _windows(demo, keys, low_keys, cams, i, h, to):
    s = demo.state(keys)
    idx = np.clip(np.arange(i - h + 1, i + 1), 0, None)
    oi = np.clip(np.arange(i - to + 1, i + 1), 0, None)
    low = demo.state(low_keys)
    return s[idx], low[oi], {c: demo.obs[f"{c}_image"][oi] for c in cams}


def test_live_windows_equal_converted_windows(make_bag, tmp_path, sim_spec, push_bag):
    def gap(topic, i, stamp, msg):  # 120 ms without follower states at 1.5 s: the demo splits there
        return None if topic == sim_spec.follower.topic and 1.5 <= stamp - 1_700_000_000.0 < 1.62 else msg

    bag = make_bag("demo", edit=gap, duration_s=4.0)
    out = tmp_path / "ds.hdf5"
    summary = convert_bags([bag], sim_spec, out, progress=False, config=None)
    assert summary["totals"]["demos"] == 2, summary["bags"][0]

    live = Resampler(sim_spec)
    w = sim_spec.windows
    with DatasetFile(out) as ds:
        demos = [ds.load_demo(n) for n in ds.demo_names]
        keys = ds.state_keys()
    low_keys = [f.key for f in sim_spec.conditioning.low_dim]
    cams = list(sim_spec.conditioning.cameras)
    ticks = [(float(t), d, i) for d in demos for i, t in enumerate(d.timestamps_s)]
    compared = 0
    k = 0

    def check_ready():
        nonlocal k, compared
        ready = live.ready_time_s()
        while k < len(ticks) and ready is not None and ticks[k][0] <= ready:
            t, demo, i = ticks[k]
            obs = live.observation(t)
            assert not isinstance(obs, NotReady), obs
            assert obs.stamp_s == t
            x0, low, imgs = _windows(demo, keys, low_keys, cams, i, w.horizon, w.obs_window)
            np.testing.assert_array_equal(obs.state_history.astype(np.float32), x0.astype(np.float32))
            np.testing.assert_array_equal(obs.low_dim.astype(np.float32), low.astype(np.float32))
            for c in cams:
                np.testing.assert_array_equal(obs.images[c], imgs[c])
            # ... and equal to the training library's own window of that tick.
            train = observation_at(demo, i, sim_spec)
            np.testing.assert_array_equal(obs.state_history.astype(np.float32), train.state_history.astype(np.float32))
            np.testing.assert_array_equal(obs.low_dim.astype(np.float32), train.low_dim.astype(np.float32))
            assert all(np.array_equal(obs.images[c], train.images[c]) for c in cams)
            compared += 1
            k += 1

    push_bag(live, sim_spec, bag, after=check_ready)
    assert compared == len(ticks) == summary["totals"]["ticks"]
    # The second demo starts after the gap: its first window is all padding of its first state.
    second = demos[1]
    assert second.provenance["starts"].startswith("after gap")
