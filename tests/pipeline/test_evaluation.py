"""Closed-loop evaluation: latency really delays chunks, only held-out scenes, mismatching checkpoints refused.

Uses the quick run's Temporal Policy checkpoint (real weights, real bridge core, real simulated cell).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from tp_policy_node.checkpoint import CheckpointError
from tp_policy_node.evaluation.config import EvalConfig
from tp_policy_node.evaluation.demo_replay import ReplayError, replay_demos
from tp_policy_node.evaluation.episode import run_episode
from tp_policy_node.evaluation.runner import evaluate, load_policy
from tp_policy_node.evaluation.seeds import HeldOutError, checkpoint_demo_seeds, dataset_seeds
from tp_wam_bridge.cell_spec import load_cell_spec
from tp_wam_bridge.control.config import load_bridge_config
from tp_wam_bridge.modes import Mode
from tp_wam_bridge.sim.config import SimCellConfig
from tp_wam_bridge.sim.lockstep import RunObserver


@pytest.fixture(scope="module")
def tp_ckpt(quick_run):
    return quick_run[0] / "train" / "temporal"


@pytest.fixture(scope="module")
def policy(tp_ckpt, sim_spec):
    torch.set_num_threads(1)
    return load_policy(tp_ckpt, sim_spec)


class ExecutorProbe(RunObserver):
    """Per control cycle: the bridge's mode, and when the executor first played each chunk (with its fields)."""

    def __init__(self, bridge):
        self.bridge = bridge
        self.first_seen: dict[int, tuple[float, float, float]] = {}  # seq -> (t, chunk stamp, latency field)
        self.first_policy_s: float | None = None

    def on_command(self, state, command):
        cur = self.bridge.executor.current
        if cur is not None and cur.chunk.sequence not in self.first_seen:
            self.first_seen[cur.chunk.sequence] = (state.t_s, cur.chunk.stamp_s, cur.chunk.inference_latency_s)
        if self.bridge.mode == Mode.POLICY and self.first_policy_s is None:
            self.first_policy_s = state.t_s


def _run_with_probe(policy, spec, config):
    probes = []

    def observers(cell, bridge):
        probes.append(ExecutorProbe(bridge))
        return probes

    result = run_episode(policy, spec, 0, 100_000, config, SimCellConfig(), load_bridge_config(),
                         extra_observers=observers)
    return result, probes[0]


@pytest.mark.parametrize("latency_s", [0.25, 0.07])
def test_chunk_reaches_the_executor_only_after_its_inference_latency(policy, sim_spec, latency_s):
    cfg = EvalConfig(episodes=1, max_episode_s=2.0, latency="fixed", fixed_latency_s=latency_s, replan="tick",
                     transport_every=0, contact_sheet_episode=None)
    result, probe = _run_with_probe(policy, sim_spec, cfg)
    assert result.chunks >= 5 and len(probe.first_seen) >= 5
    delay = cfg.tick_offset_s + latency_s  # the tick runs one cycle after the grid tick, then inference
    np.testing.assert_allclose(np.asarray(result.delivery_delay_ms) / 1e3, delay, atol=1e-9)
    for t_seen, stamp, latency_field in probe.first_seen.values():
        assert abs(stamp * 10 - round(stamp * 10)) < 1e-6  # observations on the 10 Hz grid
        assert latency_field == pytest.approx(delay, abs=1e-9)
        # Adopted at the first control cycle at or after its delivery: never before, at most a cycle later.
        assert stamp + delay - 1e-9 <= t_seen < stamp + delay + 0.002 + 1e-9
    # The bridge holds until the first chunk arrives.
    assert probe.first_policy_s >= delay - 1e-9
    assert result.mode_changes[0].startswith(f"{probe.first_policy_s:.2f}s HOLD->POLICY")


def test_the_default_schedule_is_the_receding_horizon_the_node_runs(policy, sim_spec):
    """replan: execute (the default, the node's schedule, serve/replan.py): a chunk every K - 1 ticks, each adopted
    before the 8 executed rows of the one in use ran out, so the bridge never holds after the first chunk (the
    harness also tells the bridge at every tick that the policy is alive, as the node's status does)."""
    cfg = EvalConfig(episodes=1, max_episode_s=3.0, latency="fixed", fixed_latency_s=0.05, transport_every=0,
                     contact_sheet_episode=None)
    assert cfg.replan == "execute" and cfg.backend == "auto"
    result, probe = _run_with_probe(policy, sim_spec, cfg)
    stamps = sorted(stamp for _, stamp, _ in probe.first_seen.values())
    assert len(stamps) >= 3
    np.testing.assert_allclose(np.diff(stamps), 0.7, atol=1e-6)  # K - 1 = 7 ticks apart
    seen = sorted(probe.first_seen.values())
    for (_, prev_stamp, _), (t_seen, _, _) in zip(seen, seen[1:]):
        assert t_seen < prev_stamp + 0.8  # adopted before the previous chunk's 8th executed row
    assert [m.split(":")[0].split(" ")[1] for m in result.mode_changes] == ["HOLD->POLICY"]


def test_measured_latency_delays_by_the_measured_time(policy, sim_spec):
    cfg = EvalConfig(episodes=1, max_episode_s=1.5, latency="cpu", replan="tick", transport_every=0,
                     contact_sheet_episode=None)
    result, probe = _run_with_probe(policy, sim_spec, cfg)
    delays = np.asarray(result.delivery_delay_ms)
    cpu = np.asarray(result.latency_cpu_ms)
    assert np.all(cpu > 1.0)  # a real network evaluation costs milliseconds
    np.testing.assert_allclose(delays, cpu + 1e3 * cfg.tick_offset_s, rtol=1e-6)
    first = min(probe.first_seen)
    t_seen, stamp, latency_field = probe.first_seen[first]
    assert latency_field == pytest.approx(cfg.tick_offset_s + cpu[0] / 1e3, rel=1e-6)
    assert t_seen >= stamp + latency_field - 1e-9


def test_demo_seeds_are_traced_and_refused(quick_run, tp_ckpt, policy):
    out = quick_run[0]
    assert dataset_seeds(out / "data" / "demos.hdf5").seeds == {0, 1, 2}
    assert checkpoint_demo_seeds(policy.meta).seeds == {0, 1, 2}
    with pytest.raises(HeldOutError, match=r"evaluation seeds \[1, 2\] are scenes the checkpoint"):
        evaluate(tp_ckpt, EvalConfig(episodes=3, seed=1), policy=policy)
    # The quick job's policy evaluations used held-out scenes only; the demo replay (the ceiling) replays each
    # demo on its own scene, and says so.
    for ev in (out / "eval").glob("*/eval.json"):
        report = json.loads(ev.read_text())
        seeds = {e["seed"] for e in report["episodes"]}
        if ev.parent.name == "demo_replay":
            assert seeds <= {0, 1, 2} and "training scenes" in report["seeds"]["notes"][0]
        else:
            assert seeds and not seeds & {0, 1, 2} and min(seeds) >= 100_000


def test_checkpoint_for_another_cell_spec_is_refused_naming_the_mismatch(tp_ckpt, tmp_path, tool):
    latest = (tp_ckpt / "checkpoints" / "LATEST").read_text().strip()
    other = tmp_path / "other_cell"
    shutil.copytree(tp_ckpt / "checkpoints" / latest, other)
    meta = json.loads((other / "policy.json").read_text())
    meta["cell_spec"]["cameras"][0]["policy_width"] = 64  # trained on another cell's front camera size
    (other / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"camera front policy size 64x72 != 108x72"):
        evaluate(other, EvalConfig(episodes=1), spec=load_cell_spec("cell_sim"))
    # On cell_sim named (without --spec the tool would run it on its own simulated-cell spec, which it fits).
    proc = tool("evaluate.py", "--ckpt", str(other), "--episodes", "1", "--spec", "cell_sim")
    assert proc.returncode == 2
    assert "does not match cell spec 'wam_mug_hang_sim'" in proc.stderr and "64x72 != 108x72" in proc.stderr


def test_a_demo_replayed_as_chunks_through_the_bridge_succeeds(quick_run, sim_spec):
    """The perfect imitator (evaluation/demo_replay.py) checks the whole path the learned policies take, from
    the bag through the converter's 10 Hz grid, the chunk rows' timing and the hand columns, to the bridge's
    executor and the sim."""
    from tp_wam_bridge.sim.config import load_sim_config

    out = quick_run[0]
    config = EvalConfig(episodes=1, latency="fixed", fixed_latency_s=0.05)
    report = replay_demos(out / "data" / "demos.hdf5", config, sim_spec, load_sim_config(out / "sim_config.yaml"),
                          load_bridge_config())
    (episode,) = report["episodes"]
    assert episode["seed"] == 0 and report["checkpoint"]["method"] == "demo_replay"
    assert episode["success"], (episode["phase"], episode["end_reason"], episode["events"])
    assert episode["chunks_rejected"] == 0 and list(episode["reached_s"]) == ["grasped", "carried", "aligned", "hung"]
    assert "training scenes" in report["seeds"]["notes"][0]


def test_replay_refuses_a_dataset_without_traceable_scenes(quick_run, tmp_path, tool):
    """Demos whose bags (and so their scene seeds) are gone cannot be replayed: refused, naming why."""
    src = quick_run[0] / "data" / "demos.hdf5"
    moved = tmp_path / "moved.hdf5"
    shutil.copyfile(src, moved)
    with h5py.File(moved, "r+") as f:
        for name in f["data"]:
            prov = json.loads(f["data"][name].attrs["provenance"])
            prov["source_bag"] = str(tmp_path / "gone" / Path(prov["source_bag"]).name)
            f["data"][name].attrs["provenance"] = json.dumps(prov)
    with pytest.raises(ReplayError, match=r"no demo can be replayed .*no seed record beside its bag"):
        replay_demos(moved, EvalConfig(episodes=1))
    proc = tool("evaluate.py", "--replay-demos", str(moved), "--episodes", "1")
    assert proc.returncode == 2 and "no demo can be replayed" in proc.stderr


def test_outcome_videos_keep_the_first_failure_and_delete_the_rest(tp_ckpt, policy, sim_spec, tmp_path):
    """Every episode is recorded; what stays is the first success's and the first failure's video (here the
    quick checkpoint fails both 1-second episodes: one video stays, episode 0's)."""
    config = EvalConfig(episodes=2, max_episode_s=1.0, latency="fixed", fixed_latency_s=0.05, transport_every=0,
                        outcome_videos=True, video_fps=5.0, contact_sheet_episode=None)
    report = evaluate(tp_ckpt, config, sim_spec, out_dir=tmp_path / "ev", policy=policy)
    episodes = report["episodes"]
    assert [e["success"] for e in episodes] == [False, False]
    assert episodes[0]["video"] and Path(episodes[0]["video"]).stat().st_size > 1000
    assert episodes[1]["video"] is None
    assert sorted(p.name for p in (tmp_path / "ev" / "videos").iterdir()) == [Path(episodes[0]["video"]).name]


def _children(pid: int) -> set[int]:
    try:
        return {int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()}
    except FileNotFoundError:
        return set()


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text()
    except FileNotFoundError:  # it exited between the listing and the read
        return ""


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False


def test_sigterm_stops_the_evaluation_and_its_episode_workers(tp_ckpt, tmp_path):
    import signal
    import subprocess
    import sys
    import time

    root = Path(__file__).resolve().parents[2]
    proc = subprocess.Popen([sys.executable, str(root / "tools" / "evaluate.py"), "--ckpt", str(tp_ckpt),
                             "--episodes", "40", "--workers", "2", "--quiet", "--out", str(tmp_path / "e"),
                             # eager: `auto` would build the int8 export inside the shared quick run's checkpoint,
                             # which its stage digest then no longer matches
                             "--backend", "eager"],
                            cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        workers: set[int] = set()
        while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
            # the two episode workers (the resource tracker is a third child)
            workers = {c for c in _children(proc.pid) if "spawn_main" in _cmdline(c)}
            time.sleep(0.2)
        assert len(workers) == 2, f"the workers never started: {proc.poll()} {proc.stderr.read()[-2000:]}"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 143
        deadline = time.monotonic() + 20
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "episode workers outlived the evaluation"
    finally:
        if proc.poll() is None:
            proc.kill()
