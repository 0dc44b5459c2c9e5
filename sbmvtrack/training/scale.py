"""The options a multi-GPU run sets up once: batch arithmetic and the LR rule, SyncBN, channels-last,
``torch.compile`` and deterministic kernels. The trainer calls these; each one is a plain function of
the config so that it can be tested on its own.

Batch semantics (the OSTrack-family convention): ``train.batch_size`` pairs per process per
micro-step; ``train.accum_steps`` micro-steps per optimizer step; the *global batch* of one optimizer
step is ``batch_size x processes x accum_steps``. ``data.pairs_per_epoch`` counts pairs over all
processes (the paper's 60,000 per epoch, however many GPUs), so an epoch is ``pairs_per_epoch //
global batch`` optimizer steps.

LR rule (``train.lr_scaling``): ``none`` (default) trains at ``lr_head`` / ``lr_backbone`` as written
whatever the global batch, so the paper's rates are for its global batch of 16: with 8 GPUs at 16 pairs
each either set ``batch_size: 2`` (global 16, the paper's setting) or pick the rates yourself.
``linear`` multiplies both rates by ``global batch / lr_base_batch`` (the linear scaling rule of
Goyal et al., 2017, "Accurate, Large Minibatch SGD"), with the warm-up it needs already in the
schedule (``warmup_epochs``).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import nn

from sbmvtrack.foundation.config.schema import TrainConfig
from sbmvtrack.foundation.errors import ConfigError


@dataclass(frozen=True)
class BatchPlan:
    per_process: int
    processes: int
    accum_steps: int
    iters_per_epoch: int
    lr_factor: float

    @property
    def global_batch(self) -> int:
        return self.per_process * self.processes * self.accum_steps

    def describe(self, tc: TrainConfig) -> str:
        rule = (f"linear LR scaling x{self.lr_factor:g} (global batch / lr_base_batch {tc.lr_base_batch})"
                if tc.lr_scaling == "linear" else "no LR scaling")
        return (f"{self.processes} process(es) x batch {self.per_process} x accum {self.accum_steps} = global "
                f"batch {self.global_batch}; {self.iters_per_epoch} optimizer steps per epoch; lr head "
                f"{tc.lr_head * self.lr_factor:.3g}, backbone {tc.lr_backbone * self.lr_factor:.3g} ({rule})")


def plan_batches(tc: TrainConfig, pairs_per_epoch: int, world_size: int) -> BatchPlan:
    """Derive the global batch, the epoch length and the LR factor; refuse an epoch shorter than one
    global batch (it depends on the number of processes, so the config cannot check it at load)."""
    global_batch = tc.batch_size * world_size * tc.accum_steps
    if pairs_per_epoch < global_batch:
        raise ConfigError(
            f"data.pairs_per_epoch={pairs_per_epoch} is smaller than the global batch {global_batch} "
            f"(train.batch_size={tc.batch_size} x {world_size} process(es) x train.accum_steps={tc.accum_steps})")
    factor = global_batch / tc.lr_base_batch if tc.lr_scaling == "linear" else 1.0
    return BatchPlan(tc.batch_size, world_size, tc.accum_steps, pairs_per_epoch // global_batch, factor)


def to_channels_last(module: nn.Module) -> nn.Module:
    """NHWC layout for every 4-D parameter and buffer (convolution weights); others are unchanged."""
    return module.to(memory_format=torch.channels_last)


def channels_last_batch(batch: dict) -> dict:
    """The 4-D float tensors of a batch (the images) in NHWC layout."""
    return {k: v.contiguous(memory_format=torch.channels_last)
            if isinstance(v, torch.Tensor) and v.dim() == 4 and v.is_floating_point() else v
            for k, v in batch.items()}


def compile_regions(model: nn.Module, backend: str = "inductor", mode: str | None = None) -> list[str]:
    """``torch.compile`` each block of the backbone and the head in place (regional compilation).

    The top-level forward draws RPM layouts and splits the batch by canvas orientation in Python, so
    compiling it whole would recompile for every new mix of layouts; the blocks see only tensors
    (their batch size varies, which dynamic shapes absorb). Parameter names do not change, so
    checkpoints are unaffected. A model without ``backbone`` / ``head`` is compiled as a whole.
    Returns the names of the compiled modules.
    """
    kwargs = {"backend": backend, **({"mode": mode} if mode else {})}
    backbone, head = getattr(model, "backbone", None), getattr(model, "head", None)
    if backbone is None or head is None:
        model.compile(**kwargs)
        return [""]
    names = []
    for name, child in backbone.named_children():
        blocks = list(child.named_children()) if isinstance(child, nn.ModuleList) else [("", child)]
        for sub, block in blocks:
            block.compile(**kwargs)
            names.append(f"backbone.{name}" + (f".{sub}" if sub else ""))
    head.compile(**kwargs)
    return [*names, "head"]


@contextlib.contextmanager
def kernel_policy(deterministic: bool, device: torch.device) -> Iterator[None]:
    """Deterministic kernels (``train.deterministic``) or cuDNN autotuning, for the run only.

    Deterministic: ``torch.use_deterministic_algorithms(True, warn_only=True)`` (an op without a
    deterministic kernel warns instead of stopping the run), cuDNN deterministic and not
    benchmarking, and ``CUBLAS_WORKSPACE_CONFIG=:4096:8`` when unset (CUDA needs it for deterministic
    matmuls). Otherwise cuDNN benchmarks convolution algorithms on CUDA. The previous settings come
    back afterwards.
    """
    previous = (torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled(),
                torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark)
    try:
        if deterministic:
            if device.type == "cuda":
                os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
            torch.use_deterministic_algorithms(True, warn_only=True)
            torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = True, False
        elif device.type == "cuda":
            torch.backends.cudnn.benchmark = True
        yield
    finally:
        torch.use_deterministic_algorithms(previous[0], warn_only=previous[1])
        torch.backends.cudnn.deterministic, torch.backends.cudnn.benchmark = previous[2], previous[3]
