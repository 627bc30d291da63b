"""The policy node's parameters: declared at start, checked here, resolved against the checkpoint.

    ros2 run tp_policy_node policy --ros-args -p ckpt:=runs/mug/checkpoints/LATEST -p nfe:=10

`ckpt` is required (or `replay_demo`: a recorded demo played back as chunks through this node, the ceiling of
imitation over ROS). `nfe`, `sampler`, `noise_scale` and `execute_steps` may change while the node is
active (`ros2 param set /policy nfe 4`) and apply from the next tick; the others are fixed once the node
is configured (clean it up to change them). `replan` is the receding-horizon schedule (serve/replan.py):
`execute` (default) computes a chunk when the K executed rows of the newest one are about to run out, as the
paper deploys it and as every evaluation of this project measures; `tick` one at every tick. Topic names are
separate parameters `topics.*`, declared at configure time with the checkpoint's cell spec as their defaults
(see `topic_defaults`).
"""

from __future__ import annotations

from dataclasses import dataclass

from tp_policy_node.serve.replan import REPLAN_MODES
from tp_wam_bridge.cell_spec import CellSpec, stream_read
from tp_wam_bridge.config_io import ConfigError
from tp_wam_bridge.serve.params import param

# The policy's inference backends (policy/policy.py; the same names as evaluate.py's and bench_policy.py's).
BACKENDS = ("auto", "eager", "onnx", "int8")
# What the node runs unless told otherwise; evaluations default to it too, so what is measured is what runs.
DEPLOYED_BACKEND = "auto"

# Samplers the methods offer ('' = the method's own default: ode for temporal and cfm, ddpm for ddpm).
SAMPLERS = ("", "ode", "sde", "heun", "ddpm", "ddim")


@dataclass(frozen=True)
class PolicyNodeParams:
    ckpt: str = param("", "checkpoint directory or run directory (required unless replay_demo is given)")
    replay_demo: str = param("", "DATASET.hdf5:DEMO: publish that demo's own rows as the chunks instead of a "
                             "policy's (its scene: sim_cell seed = the demo's seed); '' = run ckpt")
    device: str = param("cpu", "torch device: cpu, cuda, cuda:N or auto")
    backend: str = param(DEPLOYED_BACKEND, "eager | onnx | int8 | auto (the fastest that passed the checkpoint's int8 "
                         "accuracy gate, else onnx fp32; eager on a GPU)")
    threads: int = param(1, "CPU threads of torch and ONNX Runtime (1, as every evaluation runs it, leaves the other "
                         "cores to the bridge and the cameras; 0 = torch's default, all cores)", min=0, max=256)
    nfe: int = param(10, "integration steps per chunk", min=1, max=1000, dynamic=True)
    sampler: str = param("", "ode | sde | heun (temporal), ddpm | ddim (ddpm); '' = the method's default",
                         dynamic=True)
    noise_scale: float = param(1.0, "SDE noise: g = noise_scale * gamma", min=0.0, max=100.0, dynamic=True)
    execute_steps: int = param(0, "K: steps the bridge executes per chunk (0 = the checkpoint's, 8 of 16)",
                               min=0, max=1000, dynamic=True)
    rate_hz: float = param(10.0, "policy tick rate [Hz]", min=0.1, max=100.0)
    replan: str = param("execute", "execute: a new chunk when the K executed rows of the newest run out (receding "
                        "horizon, as evaluated) | tick: a new chunk at every tick")
    replan_lead_s: float = param(0.0, "execute: compute the next chunk this long before the rows run out "
                                 "(0 = the measured delay + one tick) [s]", min=0.0, max=10.0)
    max_input_delay_s: float = param(
        0.3, "an observation older than this at a tick (some input stopped) gives no chunk [s]", min=0.01, max=10.0
    )
    spec: str = param("", "cell spec of this cell, checked against the checkpoint's ('' = trust the checkpoint)")
    warmup: bool = param(True, "run one inference at configure so the first tick is not slow")
    autostart: bool = param(True, "configure and activate right after start (false: wait for a lifecycle manager)")
    warn_period_s: float = param(2.0, "at most one warning per problem and period [s]", min=0.0, max=3600.0)

    def validate(self) -> None:
        if self.replan not in REPLAN_MODES:
            raise ConfigError("replan", f"{self.replan!r} is not one of {list(REPLAN_MODES)}")
        if self.replay_demo and ":" not in self.replay_demo:
            raise ConfigError("replay_demo", f"{self.replay_demo!r} is not DATASET.hdf5:DEMO (e.g. data.hdf5:demo_0)")
        if self.backend not in BACKENDS:
            raise ConfigError("backend", f"{self.backend!r} is not one of {list(BACKENDS)}")
        if self.sampler not in SAMPLERS:
            raise ConfigError("sampler", f"{self.sampler!r} is not one of {list(SAMPLERS)}")
        dev = self.device
        if not (dev in ("cpu", "cuda", "auto", "mps") or (dev.startswith("cuda:") and dev[5:].isdigit())):
            raise ConfigError("device", f"{dev!r} is not a torch device (cpu, cuda, cuda:N, auto)")

    def require_ckpt(self) -> None:
        if not self.ckpt and not self.replay_demo:
            raise ConfigError("ckpt", "required: the checkpoint to run (-p ckpt:=path/to/checkpoint)")
        if self.ckpt and self.replay_demo:
            raise ConfigError("replay_demo", "give a checkpoint (ckpt) or a demo to replay (replay_demo), not both")


def resolve_device(device: str) -> str:
    if device != "auto":
        return device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def execute_steps_for(params: PolicyNodeParams, spec: CellSpec, checkpoint_k: int | None = None) -> int:
    """K from the parameter, else the checkpoint's (its policy config, else its windows); it must fit in the
    chunk after the overlap."""
    w = spec.windows
    k = params.execute_steps or checkpoint_k or w.execute
    if k > w.horizon - w.overlap:
        raise ConfigError(
            "execute_steps", f"{k} does not fit a chunk of horizon {w.horizon} after overlap {w.overlap}"
        )
    return k


def check_sampler(params: PolicyNodeParams, method: str) -> None:
    allowed = {"temporal": ("", "ode", "sde", "heun"), "cfm": ("", "ode", "heun"), "ddpm": ("", "ddpm", "ddim")}
    ok = allowed.get(method)
    if ok is not None and params.sampler not in ok:
        raise ConfigError(
            "sampler", f"{params.sampler!r} does not apply to a {method} checkpoint (use one of {list(ok)})"
        )


def noise_scale_for(params: PolicyNodeParams, default_sampler: str) -> float | None:
    """The noise scale to pass: only the SDE sampler takes one (the other samplers refuse a non-zero one)."""
    return params.noise_scale if (params.sampler or default_sampler) == "sde" else None


# ---------------------------------------------------------------------------------------------- topics
def topic_defaults(spec: CellSpec, sources: tuple[str, ...] | None = None) -> dict[str, str]:
    """{'topics.<input>': topic} for every input the checkpoint's spec reads, and the chunk output.

    Inputs: 'follower', 'leader', 'hand', 'hand_command_applied', 'scene' (the simulator's privileged scene
    state; the ones the state or the conditioning read) and 'camera.<name>' for each policy camera. `sources`
    restricts the joint inputs (the resampler's own list, when given).
    """
    used = {stream_read(f)[0] for f in tuple(spec.state) + tuple(spec.conditioning.low_dim)}
    if sources is not None:
        used &= set(sources)
    topics = {}
    for source in ("follower", "leader", "hand", "hand_command_applied", "scene"):
        if source not in used:
            continue
        if source == "hand":
            topics["topics.hand"] = spec.hand.state.topic
        elif source == "scene":
            topics["topics.scene"] = spec.scene.topic
        elif source == "hand_command_applied":
            topics["topics.hand_command_applied"] = spec.hand.applied_topic
        else:
            topics[f"topics.{source}"] = getattr(spec, source).topic
    for cam in spec.policy_cameras:
        topics[f"topics.camera.{cam.name}"] = cam.topic
    topics["topics.action_chunk"] = spec.topics.action_chunk
    topics["topics.policy_status"] = spec.topics.policy_status  # out: every tick (the bridge's liveness signal)
    topics["topics.arbitration"] = spec.topics.arbitration  # in: the schedule replans when the bridge waits
    return topics


def check_topics(values: dict[str, str]) -> None:
    for name, topic in values.items():
        if not isinstance(topic, str) or not topic or " " in topic:
            raise ConfigError(name, f"{topic!r} is not a topic name")
