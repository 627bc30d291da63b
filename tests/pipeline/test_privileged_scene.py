"""The privileged observation: the simulator's true scene state, recorded, converted, served and evaluated.

One real place demo (simulated teleoperation, written by the demo writer as a rosbags MCAP bag with small
camera images) is shared by the module: its /sim/scene_state stream, its conversion with `cell_sim_privileged`
(real HDF5), the live path against the converter, a tiny privileged checkpoint (real training) in a closed-loop
episode fed by the harness, and the refusal of that checkpoint on the real cell.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from rosbags.rosbag2 import Reader

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.data.converter import convert_bags
from tp_policy_node.data.dataset_file import DatasetFile
from tp_policy_node.data.layout import DataLayout
from tp_policy_node.data.resampler import NotReady, Resampler
from tp_policy_node.data.windows import observation_at
from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.episode import run_episode
from tp_policy_node.evaluation.runner import evaluate, load_policy
from tp_policy_node.serve.inputs import PolicyInputs, input_routes
from tp_policy_node.serve.params import topic_defaults
from tp_policy_node.train.config import build_train_config
from tp_policy_node.train.trainer import Trainer
from tp_wam_bridge.cell_spec import CellSpec, load_cell_spec
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.control.config import load_bridge_config
from tp_wam_bridge.msgs import convert as cv
from tp_wam_bridge.sim.cell import SimCell
from tp_wam_bridge.sim.config import SimCellConfig, with_task
from tp_wam_bridge.sim.demo_writer import write_demos
from tp_wam_bridge.sim.lockstep import RunObserver
from tp_wam_bridge.sim.scene_state import SCENE_STATE_NAMES

PLACE = with_task(SimCellConfig(), "place")


def _small(name: str) -> CellSpec:
    """A built-in spec with 80 x 60 camera images (same topics and rates), to keep the test bag small."""
    data = load_cell_spec(name).to_dict()
    for cam in data["cameras"]:
        cam.update(width=80, height=60, intrinsics={k: v / 4 for k, v in cam["intrinsics"].items()})
        if cam.get("policy_roi"):
            cam["policy_roi"] = [v // 4 for v in cam["policy_roi"]]
    return CellSpec.from_dict(data)


@pytest.fixture(scope="module")
def place_demo(tmp_path_factory):
    """(demo folder, bag) of one successful place demo recorded with the (small-image) cell_sim spec."""
    out = tmp_path_factory.mktemp("priv") / "demos"
    results = write_demos(out, episodes=1, style="ph", seed=0, spec=_small("cell_sim"), sim_config=PLACE)
    assert [r.written for r in results] == [True], [r.reason for r in results]
    return out, out / "demo_0000"


@pytest.fixture(scope="module")
def priv_spec():
    return _small("cell_sim_privileged")


@pytest.fixture(scope="module")
def priv_dataset(place_demo, priv_spec, tmp_path_factory):
    path = tmp_path_factory.mktemp("priv_data") / "place_priv.hdf5"
    summary = convert_bags([place_demo[1]], priv_spec, path, progress=False, config=None)
    assert summary["totals"]["demos"] == 1, summary["bags"][0]
    return path


def _scene_messages(bag, typestore, topic="/sim/scene_state"):
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t_ns, typestore.deserialize_cdr(raw, c.msgtype)) for c, t_ns, raw in reader.messages(conns)]


def test_sim_bag_records_the_true_scene_state(place_demo, typestore):
    _, bag = place_demo
    msgs = _scene_messages(bag, typestore)
    names = load_cell_spec("cell_sim").scene.joints  # the world values; the relative ones are another spec's
    assert tuple(msgs[0][1].name) == names == SCENE_STATE_NAMES[:16]
    stamps = np.array([cv.stamp_to_ns(m.header.stamp) for _, m in msgs])
    np.testing.assert_array_equal(stamps, [t for t, _ in msgs])
    assert np.allclose(np.diff(stamps), 20_000_000)  # 50 Hz
    values = np.array([np.asarray(m.position) for _, m in msgs])
    col = {n: values[:, i] for i, n in enumerate(names)}

    # At t = 0 the scene is the seed's layout (a fresh simulated cell of the same seed draws the same one).
    layout = SimCell(PLACE, load_cell_spec("cell_sim"), seed=0).layout
    np.testing.assert_allclose([col["mug_x"][0], col["mug_y"][0]], layout.mug_xy_m)
    yaw = layout.mug_yaw_rad
    np.testing.assert_allclose([col["mug_handle_x"][0], col["mug_handle_y"][0]], [np.cos(yaw), np.sin(yaw)],
                               atol=1e-12)
    np.testing.assert_allclose([col["mug_up_x"][0], col["mug_up_y"][0], col["mug_up_z"][0]], [0, 0, 1])
    np.testing.assert_allclose([col["coaster_x"][0], col["coaster_y"][0]], layout.coaster_xy_m)
    assert np.all(values[:, 11:] == 0.0)  # no tree in the place scene: its values are the constant 0
    # The mug moves with the hand: lifted off the table, then set down on the coaster (the demo succeeded).
    table_z = col["mug_z"][0]
    assert col["mug_z"].max() > table_z + 0.03
    end = np.array([col["mug_x"][-1] - col["coaster_x"][-1], col["mug_y"][-1] - col["coaster_y"][-1]])
    assert np.linalg.norm(end) < PLACE.scene.place.center_tolerance_m
    assert np.linalg.norm(end) > 0 and abs(col["mug_z"][-1] - table_z) < 1e-6
    assert np.all(np.abs(np.linalg.norm(values[:, 6:9], axis=1) - 1) < 1e-9)


def test_privileged_dataset_has_the_scene_columns_by_name(priv_dataset, place_demo, typestore):
    with DatasetFile(priv_dataset) as ds:
        spec = ds.spec
        demo = ds.load_demo(ds.demo_names[0])
    assert spec.privileged and spec.observation_kind == "privileged (state only)" and not spec.policy_cameras
    layout = DataLayout.from_spec(spec)
    assert layout.low_dim_names[4:] == tuple(f"scene_state.{n}" for n in spec.scene.joints)
    assert layout.cameras == ()
    scene = demo.obs["scene_state"]
    assert scene.shape == (len(demo), len(spec.scene.joints))
    # Each tick holds the scene message of that very stamp (50 Hz messages fall on every 10 Hz tick).
    msgs = {cv.stamp_to_ns(m.header.stamp): np.asarray(m.position) for _, m in _scene_messages(place_demo[1],
                                                                                              typestore)}
    for i in (0, len(demo) // 2, len(demo) - 1):
        t_ns = int(round(float(demo.timestamps_s[i]) * 1e9))
        np.testing.assert_array_equal(scene[i], msgs[t_ns].astype(scene.dtype))


def _with_cameras(spec: CellSpec) -> CellSpec:
    """What a user writes for cameras + scene: the privileged spec with `conditioning.cameras: [front, wrist]`."""
    data = spec.to_dict()
    data["conditioning"]["cameras"] = ["front", "wrist"]
    return CellSpec.from_dict(data)


@pytest.mark.parametrize("cameras", [False, True], ids=["state_only", "scene_and_cameras"])
def test_live_privileged_observation_equals_the_converters(priv_dataset, place_demo, priv_spec, typestore, cameras,
                                                           tmp_path):
    """The policy node's routing (topics from the spec, PolicyInputs) gives bit-exactly the training windows."""
    spec, path = priv_spec, priv_dataset
    if cameras:
        spec, path = _with_cameras(priv_spec), tmp_path / "scene_and_cameras.hdf5"
        assert spec.observation_kind == "privileged + cameras"
        convert_bags([place_demo[1]], spec, path, progress=False, config=None)
    priv_spec = spec
    with DatasetFile(path) as ds:
        demo = ds.load_demo(ds.demo_names[0])
    topics = topic_defaults(priv_spec)
    assert topics["topics.scene"] == "/sim/scene_state"
    assert any(k.startswith("topics.camera") for k in topics) == cameras
    routes = input_routes(topics)
    inputs = PolicyInputs(Resampler(priv_spec))
    ticks = list(enumerate(demo.timestamps_s.tolist()))
    compared = 0
    with Reader(place_demo[1]) as reader:
        for conn, _, raw in reader.messages():
            if conn.topic not in routes:
                continue
            assert inputs.on_message(conn.topic, typestore.deserialize_cdr(raw, conn.msgtype), routes=routes) is None
            ready = inputs.resampler.ready_time_s()
            while ticks and ready is not None and ticks[0][1] <= ready:
                i, t = ticks.pop(0)
                obs = inputs.resampler.observation(t)
                assert not isinstance(obs, NotReady), obs
                train = observation_at(demo, i, priv_spec)
                np.testing.assert_array_equal(obs.low_dim.astype(np.float32), train.low_dim.astype(np.float32))
                np.testing.assert_array_equal(obs.state_history.astype(np.float32),
                                              train.state_history.astype(np.float32))
                assert set(obs.images) == set(train.images) == ({"front", "wrist"} if cameras else set())
                for c in obs.images:
                    np.testing.assert_array_equal(obs.images[c], train.images[c])
                compared += 1
    assert compared >= len(demo) - 1 and inputs.received["scene"] > 5 * compared - 10


@pytest.fixture(scope="module")
def priv_ckpt(priv_dataset, tmp_path_factory):
    """A tiny Temporal Policy trained (a few real steps) on the privileged dataset."""
    torch.set_num_threads(1)
    cfg = build_train_config({
        "preset": "cpu", "data": {"path": str(priv_dataset), "valid_fraction": 0.0},
        "policy": {"method": {"name": "temporal"}, "network": "unet",
                   "unet": {"down_dims": [16, 32], "time_embed_dim": 16, "n_groups": 8}},
        "batch_size": 8, "steps": 3, "log_every": 1, "val_every": 3, "val_batches": 1, "ckpt_every": 3,
        "optim": {"lr": 1e-3, "warmup_steps": 1}, "progress": False,
    })
    run = tmp_path_factory.mktemp("priv_train") / "run"
    Trainer(cfg, run).run()
    return run


class _SeenPolicy:
    """The policy, recording the low-dim rows of every observation it is asked to act on."""

    def __init__(self, policy):
        self._policy, self.seen = policy, []

    def __getattr__(self, name):
        return getattr(self._policy, name)

    def act(self, obs, **kw):
        self.seen.append((obs.stamp_s, np.array(obs.low_dim[-1])))
        return self._policy.act(obs, **kw)


class _SceneLog(RunObserver):
    def __init__(self):
        self.by_stamp = {}

    def on_scene_state(self, scene):
        self.by_stamp[round(scene.stamp_s, 6)] = scene.values.copy()


def test_closed_loop_episode_of_a_privileged_checkpoint_is_fed_the_scene(priv_ckpt, priv_spec):
    policy = _SeenPolicy(load_policy(priv_ckpt, priv_spec))
    log = _SceneLog()
    cfg = EvalConfig(episodes=1, max_episode_s=1.5, latency="fixed", fixed_latency_s=0.05, replan="tick",
                     transport_every=0, contact_sheet_episode=None, nfe=2)
    result = run_episode(policy, priv_spec, 0, 100_000, cfg, PLACE, load_bridge_config(),
                         extra_observers=lambda cell, bridge: [log])
    assert result.error is None and result.chunks >= 5, (result.end_reason, result.tick_problem_examples)
    assert not any("scene" in k for k in result.tick_problems), result.tick_problem_examples
    assert len(policy.seen) == result.chunks
    for stamp, low in policy.seen:  # the last observed row's scene part is the simulator's scene at that tick
        np.testing.assert_allclose(low[4:], log.by_stamp[round(stamp, 6)], rtol=0, atol=1e-12)


def test_privileged_checkpoint_is_refused_on_the_real_cell_naming_both(priv_ckpt):
    with pytest.raises(CheckpointError) as err:
        load_policy(priv_ckpt, load_cell_spec("cell_real"))
    text = str(err.value)
    assert "'wam_mug_hang_sim_privileged'" in text and "'wam_mug_hang_real'" in text
    assert "privileged (state only)" in text and "scene_state" in text


def test_evaluate_without_a_spec_runs_a_privileged_checkpoint_on_its_own_spec(priv_ckpt):
    cfg = EvalConfig(episodes=1, max_episode_s=1.0, latency="fixed", replan="tick", transport_every=0,
                     contact_sheet_episode=None, nfe=1, backend="eager")
    report = evaluate(priv_ckpt, cfg, spec=None, sim_config=PLACE)
    assert report["checkpoint"]["cell_spec"] == "wam_mug_hang_sim_privileged"
    assert report["checkpoint"]["observation"] == "privileged (state only)"
    assert report["episodes"][0]["chunks"] > 0


def test_a_scene_source_without_a_scene_stream_is_a_config_error():
    data = load_cell_spec("cell_real").to_dict()
    data["conditioning"]["low_dim"].append({"key": "scene_state", "source": "scene", "field": "position"})
    with pytest.raises(ConfigError) as err:
        CellSpec.from_dict(data)
    index = len(data["conditioning"]["low_dim"]) - 1
    assert err.value.key == f"conditioning.low_dim[{index}].source" and "no" in str(err.value)
    data = load_cell_spec("cell_sim_privileged").to_dict()
    data["conditioning"]["low_dim"][1]["field"] = "velocity"
    with pytest.raises(ConfigError, match="only has field 'position'"):
        CellSpec.from_dict(data)


QUICK_PRIVILEGED = """\
spec: cell_sim_privileged
demos: {episodes: 2}
replay_episodes: 1
training: {methods: [temporal]}
runs: [{method: temporal, nfe: 2, episodes: 1, videos: [0], contact_sheet: true}]
headline: [temporal, 2]
"""


def test_quick_main_job_runs_end_to_end_on_the_privileged_spec(tool, tmp_path):
    """demos -> bags -> dataset -> train -> evaluate -> report with `spec: cell_sim_privileged` (the CI variant,
    trimmed to one method and one evaluation); the report and the evaluation name the observation kind."""
    cfg = tmp_path / "privileged.yaml"
    cfg.write_text(QUICK_PRIVILEGED)
    out = tmp_path / "quick_priv"
    proc = tool("demo.py", "--quick", "--task", "lift", "--config", str(cfg), "--out", str(out), timeout=600.0)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    report = (out / "report" / "report.md").read_text()
    assert "Observation: `privileged (state only)` (cell spec `cell_sim_privileged`)" in report
    assert "Every row: task `lift`, observation `privileged (state only)`" in report
    with DatasetFile(out / "data" / "demos.hdf5") as ds:
        assert ds.spec.privileged
        demo = ds.load_demo(ds.demo_names[0])
    assert demo.obs["scene_state"].shape[1] == len(load_cell_spec("cell_sim_privileged").scene.joints)
    assert not any(k.endswith("_image") for k in demo.obs)  # state only: no frames in the dataset
    ev = json.loads((out / "eval" / "temporal_nfe2" / "eval.json").read_text())
    assert ev["checkpoint"]["observation"] == "privileged (state only)"
    assert ev["checkpoint"]["cell_spec"] == "wam_mug_hang_sim_privileged"
    episode = ev["episodes"][0]
    assert episode["chunks"] > 0 and not episode["tick_problems"], episode["tick_problem_examples"]


def test_demos_without_cameras_convert_to_the_same_privileged_dataset(place_demo, priv_spec, priv_dataset,
                                                                      tmp_path):
    """cameras=False (sim_demos.py --no-cameras, the main job's demos.cameras: auto on a state-only spec): the
    same demo without the camera topics, and the privileged dataset converted from it is the one from the bag
    with cameras, value for value. A spec whose policy looks through a camera is refused."""
    import h5py

    out = tmp_path / "demos"
    results = write_demos(out, episodes=1, style="ph", seed=0, spec=priv_spec, sim_config=PLACE, cameras=False)
    assert [r.written for r in results] == [True], [r.reason for r in results]
    with Reader(out / "demo_0000") as reader:
        topics = {c.topic for c in reader.connections}
    assert not any(t.startswith("/cameras/") for t in topics), topics
    assert {"/sim/scene_state", "/follower/joint_states", "/bhand/command_applied"} <= topics
    assert results[0].bag_bytes < 0.5 * sum(p.stat().st_size for p in place_demo[1].rglob("*") if p.is_file())

    path = tmp_path / "nocam.hdf5"
    assert convert_bags([out / "demo_0000"], priv_spec, path, progress=False, config=None)["totals"]["demos"] == 1
    with h5py.File(priv_dataset, "r") as a, h5py.File(path, "r") as b:
        (da,), (db,) = list(a["data"].values()), list(b["data"].values())
        names = []
        da.visit(lambda n: names.append(n) if isinstance(da[n], h5py.Dataset) else None)
        assert "actions" in names and any("scene" in n for n in names), names
        for n in names:
            np.testing.assert_array_equal(da[n][()], db[n][()], err_msg=n)

    with pytest.raises(ValueError, match="conditions the policy on cameras"):
        write_demos(tmp_path / "refused", episodes=1, style="ph", seed=0, spec=_small("cell_sim"),
                    sim_config=PLACE, cameras=False)


def test_scene_trace_of_a_closed_loop_episode(priv_ckpt, priv_spec, tool):
    """evaluation/trace.py: values the spec does not read (computed from the same scene) every `every_s` of a real
    episode, with the phase; tools/trace_scene.py prints them and names an unknown value."""
    from tp_policy_node.evaluation.trace import trace_episode
    from tp_wam_bridge.sim.scene import TASK_PHASES

    cfg = EvalConfig(episodes=1, max_episode_s=1.0, latency="fixed", fixed_latency_s=0.05, transport_every=0,
                     contact_sheet_episode=None, nfe=2)
    names = ("mug_z", "grasp_in_mug_z", "hole_across_peg")
    result, rows = trace_episode(load_policy(priv_ckpt, priv_spec), priv_spec, 100_000, cfg, PLACE,
                                 load_bridge_config(), names, every_s=0.1)
    assert result.error is None and result.chunks > 0
    t = np.array([r.t_s for r in rows])
    assert len(rows) >= 9 and np.allclose(np.diff(t), 0.1, atol=0.021)  # on the 50 Hz scene stream
    z = np.array([r.values[0] for r in rows])
    np.testing.assert_allclose(z[0], PLACE.scene.table_height_m)  # the mug on the table at the start
    assert all(r.values[2] == 0.0 for r in rows)  # no peg in the place scene
    assert len({float(r.values[1]) for r in rows}) > 1  # the hand moves against the mug
    assert {r.phase for r in rows} <= set(TASK_PHASES["place"])
    chunks = []
    again, _ = trace_episode(load_policy(priv_ckpt, priv_spec), priv_spec, 100_000, cfg, PLACE, load_bridge_config(),
                             names, every_s=0.1, chunk_columns=("bhand_grasp_vel", "wam_j2"), chunks=chunks)
    assert len(chunks) == again.chunks and all(c.values.shape == (priv_spec.windows.horizon, 2) for c in chunks)
    assert [c.stamp_s for c in chunks] == sorted(c.stamp_s for c in chunks)
    assert len({float(c.values[-1, 1]) for c in chunks}) > 1  # the planned J2 moves from chunk to chunk
    with pytest.raises(ValueError, match="wam_j9"):
        trace_episode(load_policy(priv_ckpt, priv_spec), priv_spec, 100_000, cfg, PLACE, load_bridge_config(),
                      names, chunk_columns=("wam_j9",), chunks=[])
    with pytest.raises(ValueError, match="nope"):
        trace_episode(load_policy(priv_ckpt, priv_spec), priv_spec, 100_000, cfg, PLACE, load_bridge_config(),
                      ("nope",))
    proc = tool("trace_scene.py", "--ckpt", str(priv_ckpt), "--seeds", "100000", "--values", "nope",
                "--task", "place")
    assert proc.returncode == 2 and "nope" in proc.stderr


def test_release_commitment_before_a_place_demo_lets_go(priv_ckpt, priv_dataset, tool):
    """metrics/release.py: the demo's release tick (first opening after the grasp) and, at the ticks before it,
    the chunks' fastest commanded opening; tools/offline_eval.py --release reports it."""
    import json

    from tp_policy_node.checkpoint import resolve_checkpoint_dir
    from tp_policy_node.data.dataset_file import DatasetFile
    from tp_policy_node.metrics.release import release_commitment, release_tick
    from tp_policy_node.policy.policy import Policy

    assert release_tick(np.array([0, 0, 1.5, 1.5, 0, 0, -1.5, -1.5, 0])) == 6
    assert release_tick(np.array([0, -1.5, 0, 0])) is None  # opened before ever closing: no release
    assert release_tick(np.array([0, 1.5, 0, 0])) is None
    policy = Policy.from_checkpoint(resolve_checkpoint_dir(priv_ckpt))
    with DatasetFile(priv_dataset) as ds:
        demo = ds.load_demo(ds.demo_names[0])
    grasp = demo.state(policy.layout.state_keys)[:, list(policy.layout.state_names).index("bhand_grasp_vel")]
    r = release_tick(grasp)
    assert r is not None and grasp[r] < -0.5 and (grasp[:r] >= -0.5).all() and (grasp[:r] > 0.5).any()
    out = release_commitment(policy, [demo], before_ticks=4, nfe=2)
    assert out["demos"] == 1 and out["per_demo"][0]["release_tick"] == r and out["offsets"] == [-4, -3, -2, -1]
    assert all(0.0 <= s <= 1.0 for s in out["share_committed"]) and len(out["mean_fastest_open_rad_s"]) == 4
    with pytest.raises(ValueError, match="nope"):
        release_commitment(policy, [demo], column="nope")
    proc = tool("offline_eval.py", "--ckpt", str(priv_ckpt), "--data", str(priv_dataset), "--split", "all",
                "--stride", "50", "--nfe", "2", "--no-fk", "--release", "4")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)["release"]
    assert report["demos"] == 1 and report["per_demo"][0]["release_tick"] == r
