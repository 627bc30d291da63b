"""The dataset file: written atomically, read back exactly, bad files refused with the reason."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from tp_policy_node.data.dataset_file import DatasetError, DatasetFile, DatasetWriter


def _demo(n, rng):
    return {
        "follower_joint_pos": rng.normal(size=(n, 7)),
        "hand_command_applied": rng.normal(size=(n, 2)),
        "hand_joint_pos": rng.normal(size=(n, 4)),
        "front_image": rng.integers(0, 255, (n, 8, 8, 3), dtype=np.uint8),
    }


def test_write_and_read_back(tmp_path, sim_spec):
    rng = np.random.default_rng(0)
    path = tmp_path / "ds.hdf5"
    demos = [_demo(5, rng), _demo(7, rng)]
    with DatasetWriter(path, sim_spec, attrs={"created_by": "test"}) as w:
        for i, d in enumerate(demos):
            w.add_demo(d, np.arange(len(d["front_image"])) * 0.1, {"source": f"bag_{i}"}, split="train")
        assert not path.exists(), "the file must appear only on close"
    with DatasetFile(path) as ds:
        assert ds.spec == sim_spec and ds.rate_hz == 10.0
        assert ds.demo_names == ["demo_0", "demo_1"] and ds.split("train") == ["demo_0", "demo_1"]
        demo = ds.load_demo("demo_1")
        assert demo.provenance == {"source": "bag_1"} and len(demo) == 7
        np.testing.assert_array_equal(demo.obs["front_image"], demos[1]["front_image"])
        s = demo.state(ds.state_keys())
        assert s.shape == (7, 9)
        np.testing.assert_allclose(s[:, :7], demos[1]["follower_joint_pos"], rtol=1e-6)
        assert ds.attrs["total"] == 12


def test_failed_writer_leaves_no_file(tmp_path, sim_spec):
    path = tmp_path / "ds.hdf5"
    bad = _demo(3, np.random.default_rng(1))
    bad["follower_joint_pos"][1, 2] = np.nan
    with pytest.raises(DatasetError, match="follower_joint_pos.*NaN"):
        with DatasetWriter(path, sim_spec) as w:
            w.add_demo(bad, np.arange(3) * 0.1)
    assert list(tmp_path.iterdir()) == []


def test_bad_files(tmp_path, sim_spec):
    with pytest.raises(DatasetError, match="does not exist"):
        DatasetFile(tmp_path / "nope.hdf5")
    junk = tmp_path / "junk.hdf5"
    junk.write_bytes(b"\x89HDF\r\n garbage" * 10)
    with pytest.raises(DatasetError, match="not a readable HDF5 file"):
        DatasetFile(junk)
    empty = tmp_path / "empty.hdf5"
    with h5py.File(empty, "w") as f:
        f.create_group("data")
    with pytest.raises(DatasetError, match="no demo_N groups"):
        DatasetFile(empty)


def test_robomimic_layout_loads_with_given_keys(tmp_path):
    path = tmp_path / "robomimic.hdf5"
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = 3
        data.attrs["env_args"] = '{"env_name": "Lift"}'
        for name in ("demo_10", "demo_2"):
            g = data.create_group(name)
            g.attrs["num_samples"] = 3
            g.create_dataset("actions", data=np.zeros((3, 7)))
            g.create_dataset("obs/robot0_joint_pos", data=np.ones((3, 7)))
            g.create_dataset("obs/robot0_gripper_qpos", data=np.ones((3, 2)))
    with DatasetFile(path) as ds:
        assert ds.demo_names == ["demo_2", "demo_10"] and ds.spec is None
        with pytest.raises(DatasetError, match="pass them"):
            ds.state_keys()
        d = ds.load_demo("demo_2", ["robot0_joint_pos", "robot0_gripper_qpos"])
        assert d.state(["robot0_joint_pos", "robot0_gripper_qpos"]).shape == (3, 9)
        with pytest.raises(DatasetError, match="lacks obs keys \\['agentview_image'\\]"):
            ds.load_demo("demo_2", ["agentview_image"])


def test_finished_artifacts_have_normal_permissions(tmp_path, sim_spec):
    import os

    from tp_wam_bridge.config_io import atomic_write_text

    mask = os.umask(0o022)
    try:
        path = tmp_path / "ds.hdf5"
        with DatasetWriter(path, sim_spec) as w:
            w.add_demo(_demo(2, np.random.default_rng(0)), np.arange(2) * 0.1)
        atomic_write_text(tmp_path / "cfg.yaml", "a: 1\n")
    finally:
        os.umask(mask)
    assert (path.stat().st_mode & 0o777) == 0o644
    assert ((tmp_path / "cfg.yaml").stat().st_mode & 0o777) == 0o644
