"""DatasetWriter's streamed demos (begin_demo) and demo copies (copy_demo), used by the bag converter."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from tp_policy_node.data.dataset_file import DatasetError, DatasetFile, DatasetWriter


def _rows(n, rng, t0=0.0):
    obs = {
        "follower_joint_pos": rng.normal(size=(n, 7)),
        "hand_command_applied": rng.normal(size=(n, 2)),
        "hand_joint_pos": rng.normal(size=(n, 4)),
        "front_image": rng.integers(0, 255, (n, 6, 5, 3), dtype=np.uint8),
    }
    return obs, t0 + np.arange(n) * 0.1


def test_streamed_demo_equals_whole_demo(tmp_path, sim_spec):
    rng = np.random.default_rng(0)
    blocks = [_rows(n, rng, t0) for n, t0 in ((3, 0.0), (1, 0.3), (5, 0.4))]
    path = tmp_path / "ds.hdf5"
    with DatasetWriter(path, sim_spec) as w:
        app = w.begin_demo({"source": "a"}, split="train")
        for obs, t in blocks:
            app.append(obs, t)
        assert app.finish({"dropped_ticks": 2}) == "demo_0"
        whole = {k: np.concatenate([b[0][k] for b in blocks]) for k in blocks[0][0]}
        w.add_demo(whole, np.concatenate([b[1] for b in blocks]), {"source": "b"})
    with DatasetFile(path) as ds:
        a, b = ds.load_demo("demo_0"), ds.load_demo("demo_1")
        assert a.provenance == {"source": "a", "dropped_ticks": 2} and ds.split("train") == ["demo_0"]
        for k in whole:
            np.testing.assert_array_equal(a.obs[k], b.obs[k])
        np.testing.assert_array_equal(a.timestamps_s, b.timestamps_s)
        np.testing.assert_array_equal(a.state(ds.state_keys()), b.state(ds.state_keys()))
        assert ds.attrs["total"] == 18
        with h5py.File(path) as f:
            np.testing.assert_array_equal(f["data/demo_0/actions"][()], f["data/demo_1/actions"][()])


def test_streamed_demo_refuses_bad_blocks_and_discard_leaves_nothing(tmp_path, sim_spec):
    rng = np.random.default_rng(1)
    path = tmp_path / "ds.hdf5"
    with DatasetWriter(path, sim_spec) as w:
        app = w.begin_demo()
        obs, t = _rows(3, rng)
        app.append(obs, t)
        with pytest.raises(DatasetError, match="strictly increasing"):
            app.append(obs, t)  # same stamps again
        with pytest.raises(DatasetError, match="differ from the first block"):
            app.append({k: v for k, v in obs.items() if k != "hand_joint_pos"}, t + 1.0)
        bad = {k: v.copy() for k, v in obs.items()}
        bad["hand_joint_pos"][0, 0] = np.inf
        with pytest.raises(DatasetError, match="NaN or Inf"):
            app.append(bad, t + 1.0)
        with pytest.raises(DatasetError, match="finish or discard"):
            w.begin_demo()
        app.discard()
        app2 = w.begin_demo()
        with pytest.raises(DatasetError, match="empty demo"):
            app2.finish()
        w.add_demo(*_rows(2, rng))
    with DatasetFile(path) as ds:
        assert ds.demo_names == ["demo_0"] and len(ds.load_demo("demo_0")) == 2


def test_copy_demo_between_files(tmp_path, sim_spec):
    rng = np.random.default_rng(2)
    part = tmp_path / "part.hdf5"
    with DatasetWriter(part, sim_spec) as w:
        w.add_demo(*_rows(4, rng), {"source": "x"})
    out = tmp_path / "out.hdf5"
    with DatasetWriter(out, sim_spec) as w, h5py.File(part, "r") as src:
        w.add_demo(*_rows(2, rng))
        assert w.copy_demo(src["data/demo_0"], {"source": "x", "part": 1}, split="valid") == "demo_1"
        with pytest.raises(DatasetError, match="not a complete demo"):
            w.copy_demo(src["data"])
    with DatasetFile(out) as ds, DatasetFile(part) as p:
        a, b = ds.load_demo("demo_1"), p.load_demo("demo_0")
        assert a.provenance == {"source": "x", "part": 1} and ds.split("valid") == ["demo_1"]
        np.testing.assert_array_equal(a.obs["front_image"], b.obs["front_image"])
        assert ds.attrs["total"] == 6
