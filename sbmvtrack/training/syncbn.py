"""Synchronized BatchNorm for ``train.sync_bn``: batch statistics over the global batch under DDP.

On CUDA this is :class:`torch.nn.SyncBatchNorm`. That class refuses CPU tensors, so on any other
device the BatchNorm layers become :class:`AllReduceBatchNorm`: per channel, the sum, the sum of
squares and the count of the local batch are summed over all processes with one (differentiable)
all-reduce, in float64 so that ``E[x^2] - E[x]^2`` does not cancel. Its backward all-reduces the
gradients of those sums, so the gradient equals that of one process holding the whole global batch
(tests/training/test_scale.py checks it on 2 CPU processes under gloo). Running statistics are updated
from the global statistics and so stay equal on every rank.

Both make one collective per BatchNorm call; the caller must make every rank run the same sub-batches
(see ``SBMVTrackObjective.share_orientations``). State-dict keys are those of ``nn.BatchNorm*d``, so
checkpoints load into the plain network.
"""

from __future__ import annotations

import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.nn.modules.batchnorm import _BatchNorm


class _SumOverRanks(torch.autograd.Function):
    """All-reduce (sum) whose backward all-reduces the gradient too: d(sum_r x_r)/dx_q = 1 for every rank."""

    @staticmethod
    def forward(ctx, x: Tensor, group: object) -> Tensor:  # type: ignore[override]
        ctx.group = group
        out = x.clone()
        dist.all_reduce(out, group=group)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor) -> tuple[Tensor, None]:  # type: ignore[override]
        grad = grad.clone()
        dist.all_reduce(grad, group=ctx.group)
        return grad, None


class AllReduceBatchNorm(_BatchNorm):
    """BatchNorm whose training statistics cover all processes (any backend, CPU included)."""

    def __init__(self, num_features: int, eps: float = 1e-5, momentum: float | None = 0.1, affine: bool = True,
                 track_running_stats: bool = True, process_group: object | None = None, device=None,
                 dtype=None) -> None:
        super().__init__(num_features, eps, momentum, affine, track_running_stats, device, dtype)
        self.process_group = process_group

    def _check_input_dim(self, x: Tensor) -> None:
        if x.dim() < 2:
            raise ValueError(f"expected at least 2D input (got {x.dim()}D input)")

    def _synced(self) -> bool:
        if not (self.training and dist.is_available() and dist.is_initialized()):
            return False
        return dist.get_world_size(self.process_group) > 1

    def forward(self, x: Tensor) -> Tensor:
        if not self._synced():
            return super().forward(x)
        self._check_input_dim(x)
        channels = x.shape[1]
        dims = [0, *range(2, x.dim())]
        local = torch.cat([
            x.sum(dims, dtype=torch.float64),
            x.float().square().sum(dims, dtype=torch.float64),
            x.new_full((1,), x.numel() // max(channels, 1), dtype=torch.float64),
        ])
        group = self.process_group or dist.group.WORLD
        total = _SumOverRanks.apply(local, group)
        count = total[-1]
        mean = total[:channels] / count
        var = (total[channels : 2 * channels] / count - mean * mean).clamp_min(0.0)
        if self.track_running_stats:
            self._update_running_stats(mean.detach(), var.detach(), count.detach())
        shape = [1, channels] + [1] * (x.dim() - 2)
        scale = torch.rsqrt(var + self.eps).to(x.dtype)
        y = (x - mean.to(x.dtype).view(shape)) * scale.view(shape)
        if self.affine:
            y = y * self.weight.view(shape) + self.bias.view(shape)
        return y

    @torch.no_grad()
    def _update_running_stats(self, mean: Tensor, var: Tensor, count: Tensor) -> None:
        self.num_batches_tracked.add_(1)
        dtype = self.running_mean.dtype
        if self.momentum is None:  # cumulative average, kept on the device (no host read of the count)
            factor: float | Tensor = (1.0 / self.num_batches_tracked.double()).to(dtype)
        else:
            factor = self.momentum
        unbiased = var * count / (count - 1).clamp_min(1.0)
        self.running_mean.lerp_(mean.to(dtype), factor)
        self.running_var.lerp_(unbiased.to(dtype), factor)


def _convert(module: nn.Module, make: type[nn.Module]) -> nn.Module:
    out = module
    if isinstance(module, _BatchNorm) and not isinstance(module, (make, nn.SyncBatchNorm)):
        out = make(module.num_features, module.eps, module.momentum, module.affine, module.track_running_stats)
        if module.affine:
            with torch.no_grad():
                out.weight = module.weight
                out.bias = module.bias
        out.running_mean = module.running_mean
        out.running_var = module.running_var
        out.num_batches_tracked = module.num_batches_tracked
        out.train(module.training)
    for name, child in module.named_children():
        out.add_module(name, _convert(child, make))
    return out


def convert_sync_batchnorm(model: nn.Module, device: torch.device) -> nn.Module:
    """Every BatchNorm of ``model`` in its synchronized form for ``device`` (returns the new root)."""
    if device.type == "cuda":
        return nn.SyncBatchNorm.convert_sync_batchnorm(model)
    return _convert(model, AllReduceBatchNorm)


def count_batchnorms(model: nn.Module) -> dict[str, int]:
    """How many BatchNorm layers of each class ``model`` holds (for checks and logs)."""
    counts: dict[str, int] = {}
    for m in model.modules():
        if isinstance(m, _BatchNorm):
            counts[type(m).__name__] = counts.get(type(m).__name__, 0) + 1
    return counts

