"""Model preparation for training: the checks that need the device, SyncBN, device and memory layout,
regional ``torch.compile``, the model + objective module that DDP wraps, and how a batch runs (device,
channels-last, autocast). Each is a function of the config and the process layout (:class:`DistInfo`).
"""

from __future__ import annotations

import contextlib
import sys
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from sbmvtrack.foundation.config.schema import Config, TrainConfig
from sbmvtrack.foundation.errors import ConfigError
from sbmvtrack.training import scale
from sbmvtrack.training.batches import to_device
from sbmvtrack.training.distributed import DistInfo, wrap_ddp


def check_settings(cfg: Config, info: DistInfo) -> None:
    """What the config cannot check when it loads: the settings that depend on the device or the
    number of processes (every value's own range is checked by config/schema.py)."""
    tc = cfg.train
    if tc.amp == "fp16" and info.device.type != "cuda":
        raise ConfigError("train.amp='fp16' needs CUDA; use 'bf16' or 'off' on CPU")
    data = cfg.data
    if data.val_datasets and data.val_pairs < tc.batch_size * info.world_size:
        raise ConfigError(f"data.val_pairs={data.val_pairs} is smaller than one batch over all processes "
                          f"({tc.batch_size} x {info.world_size})")


def synced_bn(tc: TrainConfig, info: DistInfo) -> bool:
    """SyncBN only means something with more than one process."""
    return tc.sync_bn and info.distributed


def prepare_model(model: nn.Module, tc: TrainConfig, info: DistInfo) -> nn.Module:
    """SyncBN (``train.sync_bn`` under DDP), the training device and channels-last (``train.channels_last``)."""
    if synced_bn(tc, info):
        from sbmvtrack.training.syncbn import convert_sync_batchnorm

        model = convert_sync_batchnorm(model, info.device)
    elif tc.sync_bn and info.is_main:
        print("train.sync_bn: one process, so BatchNorm already sees the whole batch; nothing converted",
              file=sys.stderr)
    model = model.to(info.device)
    if tc.channels_last:
        scale.to_channels_last(model)
    return model


class ObjectiveStep(nn.Module):
    """Model + objective as one module, so DDP synchronises the objective's parameters too."""

    def __init__(self, model: nn.Module, objective: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.objective = objective

    def forward(self, batch: dict) -> tuple[torch.Tensor, dict]:
        return self.objective(self.model, batch)


def build_step_module(model: nn.Module, objective: nn.Module, tc: TrainConfig, info: DistInfo) -> nn.Module:
    """The module one training forward runs: ``model`` compiled by regions (``train.compile``, in
    place), joined with the objective, under DDP when there are several processes."""
    if tc.compile:
        scale.compile_regions(model, tc.compile_backend, tc.compile_mode)
    return wrap_ddp(ObjectiveStep(model, objective), info, tc.ddp_find_unused_parameters)


@dataclass(frozen=True)
class BatchPlacement:
    """How a batch runs: on which device, with NHWC images or not, under which autocast dtype."""

    device: torch.device
    channels_last: bool
    amp_dtype: torch.dtype | None

    @classmethod
    def of(cls, tc: TrainConfig, device: torch.device) -> BatchPlacement:
        amp_dtype = {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}[tc.amp]
        return cls(device, tc.channels_last, amp_dtype)

    def autocast(self) -> contextlib.AbstractContextManager:
        return torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.amp_dtype is not None)

    def batch(self, batch: Any) -> Any:
        """``batch`` on the device (its images channels-last if asked)."""
        batch = to_device(batch, self.device)
        return scale.channels_last_batch(batch) if self.channels_last and isinstance(batch, dict) else batch
