"""Offline evaluation of a policy on held-out demos: action error and transport metrics.

For every evaluated tick t of a demo, the policy acts on `observation_at(demo, t)` (the training windows'
very windowing) and its chunk is compared with the recorded target x1 = s[t-o+1 .. t+d]: on the executed rows
x1[o .. o+K-1] and on the whole chunk, in the state's units and in normalized units. With `trajectory=True`
the integration trajectory gives the transport cost and straightness (normalized joint space, and the
end-effector via `fk` when given).

With `fk`, the end-effector position error per chunk row (how far ahead the policy is right, in metres) comes
with two model-free references on the same ticks: holding the newest state, and extrapolating it at its last
velocity. A policy worse than "hold" one step ahead has a noise floor that the closed loop will show as jitter.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tp_policy_node.data.dataset_file import DemoArrays
from tp_policy_node.data.windows import observation_at, sample_ticks, target_at
from tp_policy_node.metrics.transport import ForwardKinematics, joint_transport_cost, pose_transport_cost, summarize


def evaluate_offline(
    policy,
    demos: Sequence[DemoArrays],
    stride: int = 5,
    nfe: int | None = None,
    sampler: str | None = None,
    noise_scale: float | None = None,
    seed: int = 0,
    fk: ForwardKinematics | None = None,
    joint_columns: Sequence[int] | None = None,
    max_ticks: int | None = None,
) -> dict:
    """Metrics over held-out demos (every `stride`-th sample tick); JSON-able dict."""
    layout = policy.layout
    rows = policy.execution_rows()
    norm = policy.state_norm
    exec_sq, chunk_sq, exec_norm_sq = [], [], []
    joint_cost, joint_straight, pose_cost, pose_straight = [], [], [], []
    latencies = []
    ee_rows = {"policy": [], "hold": [], "constant_velocity": []}
    count = 0
    for demo in demos:
        for t in sample_ticks(len(demo), layout.windows)[::stride]:
            if max_ticks is not None and count >= max_ticks:
                break
            obs = observation_at(demo, int(t), layout)
            out = policy.act(obs, nfe=nfe, sampler=sampler, noise_scale=noise_scale,
                             generator=seed + count, return_trajectory=True)
            truth = target_at(demo, int(t), layout)
            err = out.positions - truth
            exec_sq.append(err[rows] ** 2)
            chunk_sq.append(err**2)
            exec_norm_sq.append(((norm.normalize(out.positions) - norm.normalize(truth))[rows]) ** 2)
            latencies.append(out.latency_s)
            traj = np.stack(out.trajectory)
            c, s = joint_transport_cost(traj)
            joint_cost.append(c)
            joint_straight.append(s)
            if fk is not None:
                q = norm.unnormalize(traj)[..., list(joint_columns)]
                c, s = pose_transport_cost(q, fk)
                pose_cost.append(c)
                pose_straight.append(s)
                truth_p = _ee_positions(truth, fk, joint_columns)
                for key, chunk in _references(out.positions, obs.state_history, layout.windows.overlap).items():
                    ee_rows[key].append(np.linalg.norm(_ee_positions(chunk, fk, joint_columns) - truth_p, axis=1))
            count += 1
    if count == 0:
        raise ValueError("offline evaluation: no ticks to evaluate (demos too short for the windows?)")
    exec_sq = np.stack(exec_sq)
    result = {
        "ticks": count,
        "demos": [d.name for d in demos],
        "nfe": nfe,
        "sampler": sampler,
        "executed_rmse_per_dim": dict(zip(layout.state_names, np.sqrt(exec_sq.mean(axis=(0, 1))).tolist())),
        "executed_rmse": float(np.sqrt(exec_sq.mean())),
        "chunk_rmse": float(np.sqrt(np.stack(chunk_sq).mean())),
        "executed_mse_normalized": float(np.stack(exec_norm_sq).mean()),
        "transport_joint_normalized": summarize(joint_cost),
        "straightness_joint_normalized": summarize(joint_straight),
        "latency_ms": summarize(np.asarray(latencies) * 1e3),
    }
    if fk is not None:
        result["transport_ee"] = summarize(pose_cost)
        result["straightness_ee"] = summarize(pose_straight)
        result["ee_error_m_per_row"] = {k: np.mean(v, axis=0).round(5).tolist() for k, v in ee_rows.items()}
    return result


def _references(positions: np.ndarray, history: np.ndarray, overlap: int) -> dict[str, np.ndarray]:
    """The policy's chunk and the two model-free chunks on the same rows (row o-1 is the newest state s_t)."""
    h = positions.shape[0]
    steps = (np.arange(h) - (overlap - 1))[:, None]  # row i is s_t + steps[i] periods
    last, velocity = history[-1], history[-1] - history[-2]
    past = history[len(history) - overlap:]  # the overlap rows are known states
    hold = np.repeat(last[None], h, axis=0)
    extrapolated = last + steps * velocity
    hold[:overlap] = extrapolated[:overlap] = past
    return {"policy": positions, "hold": hold, "constant_velocity": extrapolated}


def _ee_positions(chunk: np.ndarray, fk: ForwardKinematics, columns) -> np.ndarray:
    """(H, 3) end-effector positions of a chunk's rows."""
    cols = list(columns)
    return np.array([fk(row[cols])[0] for row in chunk])
