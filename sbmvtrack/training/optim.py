"""The optimizer: AdamW over the paper's two parameter groups.

Every model parameter whose name starts with ``backbone.`` trains at ``lr_backbone``; everything else
(the RPM embeddings, the head, and the objective's own parameters such as the MVTM projection head)
trains at ``lr_head``. Weight decay applies to every parameter, as in the OSTrack family.

The fused AdamW kernel is used where torch has one (CUDA, CPU). Besides being one kernel per step it
takes a device flag that skips the update on the device (the ``found_inf`` input GradScaler feeds
it), which lets the trainer drop a NaN step without reading the flag on the host (:func:`step_unless`).
"""

from __future__ import annotations

import torch
from torch import nn, optim

from sbmvtrack.foundation.config.schema import TrainConfig
from sbmvtrack.training.schedule import BACKBONE_GROUP, HEAD_GROUP

BACKBONE_PREFIX = "backbone."


def build_param_groups(model: nn.Module, objective: nn.Module | None, lr_head: float,
                       lr_backbone: float) -> list[dict]:
    """Two param groups, ``backbone`` then ``head``; frozen parameters are left out."""
    backbone, head = [], []
    for name, param in model.named_parameters():
        if param.requires_grad:
            (backbone if name.startswith(BACKBONE_PREFIX) else head).append(param)
    if objective is not None:
        seen = {id(p) for p in model.parameters()}
        head.extend(p for p in objective.parameters() if p.requires_grad and id(p) not in seen)
    if not backbone:
        raise ValueError("the model has no trainable parameter named 'backbone.*': the backbone LR group is empty")
    return [
        {"name": BACKBONE_GROUP, "params": backbone, "lr": lr_backbone, "base_lr": lr_backbone},
        {"name": HEAD_GROUP, "params": head, "lr": lr_head, "base_lr": lr_head},
    ]


def build_optimizer(model: nn.Module, objective: nn.Module | None, cfg: TrainConfig,
                    lr_factor: float = 1.0) -> optim.AdamW:
    """AdamW at ``lr_factor`` x the configured rates (the LR rule's factor; 1 = as configured)."""
    groups = build_param_groups(model, objective, cfg.lr_head * lr_factor, cfg.lr_backbone * lr_factor)
    try:
        return optim.AdamW(groups, weight_decay=cfg.weight_decay, fused=True)
    except (RuntimeError, ValueError):  # no fused kernel for this device / dtype
        return optim.AdamW(groups, weight_decay=cfg.weight_decay)


def step_unless(optimizer: optim.Optimizer, skip: torch.Tensor) -> None:
    """``optimizer.step()``, except that nothing (parameters, moments, step counts) changes when the
    device flag ``skip`` is true. Optimizers that accept GradScaler's ``found_inf`` flag get it and
    decide on the device; any other optimizer costs one host read of the flag."""
    if getattr(optimizer, "_step_supports_amp_scaling", False):
        optimizer.grad_scale = None
        optimizer.found_inf = skip.detach().to(torch.float32)
        try:
            optimizer.step()
        finally:
            del optimizer.grad_scale, optimizer.found_inf
    elif not bool(skip):
        optimizer.step()
