"""Process-group setup for DDP under ``torchrun`` (NCCL on GPU, gloo on CPU) and the few collectives
the trainer needs. A plain ``python -m sbmvtrack train`` is a world of one and uses no collective.

``torchrun`` sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``; a
multi-node job is the same code with ``--nnodes``/``--rdzv-endpoint``. Checkpoints are written by rank
0 and read by every rank on resume, so multi-node runs need the run directory on a shared filesystem.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist

from sbmvtrack.runtime import available_cores, cap_threads, local_world_size, resolve_auto_device


@dataclass(frozen=True)
class DistInfo:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def resolve_device(name: str, local_rank: int, world_size: int) -> torch.device:
    """'auto' picks CUDA when available; under DDP each process takes the GPU of its local rank."""
    name = resolve_auto_device(name)
    device = torch.device(name)
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise RuntimeError(f"train.device is '{name}' but CUDA is not available")
        if world_size > 1:
            if device.index not in (None, local_rank):
                raise RuntimeError(f"train.device '{name}' names one GPU; under torchrun use 'cuda' or 'auto'")
            device = torch.device("cuda", local_rank)
        elif device.index is None:
            device = torch.device("cuda", torch.cuda.current_device())
    return device


def setup(device_name: str) -> DistInfo:
    """Join the process group when launched by torchrun; otherwise a single process."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_name, local_rank, world_size)
    if world_size > 1:  # the ranks on this machine share its cores
        cap_threads(available_cores() // local_world_size(os.environ))
    if world_size > 1 and not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, rank=rank, world_size=world_size)
    return DistInfo(rank=rank, world_size=world_size, local_rank=local_rank, device=device)


def cleanup() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def all_reduce_(tensor: torch.Tensor, info: DistInfo, op: str = "sum") -> torch.Tensor:
    """In-place all-reduce ('sum' or 'max'); a no-op in a world of one."""
    if info.distributed:
        dist.all_reduce(tensor, op=dist.ReduceOp.MAX if op == "max" else dist.ReduceOp.SUM)
    return tensor


def all_gather_objects(obj: Any, info: DistInfo) -> list[Any]:
    """``[obj of rank 0, obj of rank 1, ...]`` on every rank."""
    if not info.distributed:
        return [obj]
    out: list[Any] = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def barrier(info: DistInfo) -> None:
    if info.distributed:
        dist.barrier()
