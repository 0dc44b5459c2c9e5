"""Process-group setup for DDP under ``torchrun`` (NCCL on GPU, gloo on CPU), the DDP wrapper, the few
collectives the trainer needs and the host-side flags the ranks agree on (:class:`HostFlags`). A plain
``python -m sbmvtrack train`` is a world of one and uses no collective.

``torchrun`` sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT``; a
multi-node job is the same code with ``--nnodes``/``--rdzv-endpoint``. Checkpoints are written by rank
0 and read by every rank on resume, so multi-node runs need the run directory on a shared filesystem.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

from sbmvtrack.foundation.runtime import available_cores, cap_threads, local_world_size, resolve_auto_device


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


@contextmanager
def process_group(device_name: str) -> Iterator[DistInfo]:
    """:func:`setup` for the body, then the teardown. When the body finishes, the ranks first meet at a
    barrier, so that none tears down its gloo pairs while a peer is still busy (rank 0 writing its
    results): a CI run once saw the rank that left early abort at exit (SIGABRT, "terminate called without
    an active exception"). When it raises, no barrier: a peer may be gone."""
    info = setup(device_name)
    try:
        yield info
        barrier(info)
    finally:
        cleanup()


def wrap_ddp(module: nn.Module, info: DistInfo, find_unused_parameters: bool) -> nn.Module:
    """``module`` under DistributedDataParallel (on this rank's GPU, if any); unchanged in a world of one."""
    if not info.distributed:
        return module
    device_ids = [info.device.index] if info.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(module, device_ids=device_ids,
                                               find_unused_parameters=find_unused_parameters)


@dataclass(frozen=True)
class HostFlags:
    """The host-side conditions every rank must act on at the same step: a checkpoint is due or the
    time is up (rank 0's clocks decide, so the ranks never disagree) and a stop signal (any rank's).

    Under DDP they travel as :meth:`vector`, max-reduced with the log step's statistics (the one
    collective that reads on the host) and read back with :meth:`from_vector`.
    """

    ckpt_due: bool = False
    stop: bool = False
    time_up: bool = False

    def vector(self, info: DistInfo) -> list[float]:
        """[checkpoint due, stop signal, time up] as floats for a max over the ranks."""
        return [float(self.ckpt_due and info.is_main), float(self.stop), float(self.time_up and info.is_main)]

    @classmethod
    def from_vector(cls, values: list[float]) -> HostFlags:
        """The flags agreed on: the first three values of a max-reduced :meth:`vector`."""
        due, stop, time_up = (bool(v) for v in values[:3])
        return cls(due, stop, time_up)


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
