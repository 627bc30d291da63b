"""Single-process or torchrun DDP (multi-GPU, multi-node; gloo on CPU, nccl on CUDA).

torchrun sets RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT; without them training runs in one
process. torchrun's TCP rendezvous store listens on all interfaces (torch's behaviour); where that is not wanted
(tests, shared machines) set TP_DIST_INIT_METHOD=file:///path/to/rendezvous and GLOO_SOCKET_IFNAME=lo, and start
the processes with RANK / WORLD_SIZE yourself: then nothing listens beyond 127.0.0.1.

Every rank builds the same global batch (same indices, same noise, same crops: they are functions of the seed
and the step) and takes its own contiguous slice, so DDP's gradient average equals one process on the combined
batch.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class DistContext:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    def shard(self, global_batch: int) -> slice:
        """This rank's contiguous slice of a global batch."""
        if global_batch % self.world_size:
            raise ValueError(f"batch size {global_batch} is not divisible by the {self.world_size} DDP processes")
        per = global_batch // self.world_size
        return slice(self.rank * per, (self.rank + 1) * per)


def init_distributed(device: str = "auto") -> DistContext:
    """Join the torchrun process group if the environment names one; pick the device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() if device == "auto" else device.startswith("cuda")
    if use_cuda:
        dev = torch.device("cuda", local) if device in ("auto", "cuda") else torch.device(device)
        torch.cuda.set_device(dev)
    else:
        dev = torch.device("cpu")
    if world > 1 and not dist.is_initialized():
        init_method = os.environ.get("TP_DIST_INIT_METHOD") or "env://"
        dist.init_process_group(
            backend="nccl" if use_cuda else "gloo", init_method=init_method, rank=rank, world_size=world
        )
    return DistContext(rank=rank, world_size=world, local_rank=local, device=dev)


def all_reduce_mean(value: float, ctx: DistContext) -> float:
    if not ctx.enabled:
        return value
    t = torch.tensor([value], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t)
    return float(t.item()) / ctx.world_size


def barrier(ctx: DistContext) -> None:
    if ctx.enabled:
        dist.barrier()


def shutdown(ctx: DistContext) -> None:
    if ctx.enabled and dist.is_initialized():
        dist.destroy_process_group()
