"""The paper's learning-rate schedule for the two parameter groups (head and backbone).

Linear warm-up over ``warmup_epochs``, then a constant rate, multiplied by ``lr_gamma`` from epoch
``lr_drop_epoch`` on (paper: 5-epoch warm-up, x0.1 at epoch 240 of 300). The rate is updated every
iteration. Both groups follow the same factor, so the backbone stays at 1/10 of the head throughout.

Position convention: the factor is a function of the training position in (fractional) epochs,
``factor(e) = min(1, e / warmup_epochs) * (lr_gamma if e >= lr_drop_epoch else 1)``. Optimizer step
``i`` (0-based) of an epoch of ``n`` iterations warms up with the position where it *ends*,
``(i + 1) / n``, so the first step is never taken at rate 0, and drops with the position where it
*starts*, ``i / n``, so every step of epoch ``lr_drop_epoch`` (0-based) and none before it is dropped.
"""

from __future__ import annotations

import torch

HEAD_GROUP = "head"
BACKBONE_GROUP = "backbone"


def lr_factor(epoch: float, warmup_epochs: float, drop_epoch: float, gamma: float) -> float:
    """Multiplier of the base rates at training position ``epoch`` (fractional epochs)."""
    warm = 1.0 if warmup_epochs <= 0 else min(1.0, max(0.0, epoch) / warmup_epochs)
    drop = gamma if epoch >= drop_epoch else 1.0
    return warm * drop


def step_factor(step: int, iters_per_epoch: int, warmup_epochs: float, drop_epoch: float,
                gamma: float) -> float:
    """Multiplier used by optimizer step ``step`` (0-based, counted over the whole run)."""
    warm = lr_factor((step + 1) / iters_per_epoch, warmup_epochs, float("inf"), 1.0)
    drop = gamma if step / iters_per_epoch >= drop_epoch else 1.0
    return warm * drop


class WarmupStepSchedule:
    """Sets ``lr = base_lr * step_factor(step)`` on every param group before each optimizer step.

    The rate is a pure function of the step, so the state is only the step index; ``base_lr`` is kept
    in each param group (key ``base_lr``) so it survives an optimizer state round trip.
    """

    def __init__(self, optimizer: torch.optim.Optimizer, iters_per_epoch: int, warmup_epochs: float,
                 drop_epoch: float, gamma: float) -> None:
        if iters_per_epoch <= 0:
            raise ValueError(f"iters_per_epoch must be positive, got {iters_per_epoch}")
        self.optimizer = optimizer
        self.iters_per_epoch = iters_per_epoch
        self.warmup_epochs = warmup_epochs
        self.drop_epoch = drop_epoch
        self.gamma = gamma
        self.step_index = 0
        for group in optimizer.param_groups:
            group.setdefault("base_lr", group["lr"])
        self.apply(0)

    def factor(self, step: int) -> float:
        return step_factor(step, self.iters_per_epoch, self.warmup_epochs, self.drop_epoch, self.gamma)

    def apply(self, step: int) -> None:
        """Set the rates for optimizer step ``step``."""
        self.step_index = step
        f = self.factor(step)
        for group in self.optimizer.param_groups:
            group["lr"] = group["base_lr"] * f

    def group_lrs(self) -> dict[str, float]:
        """Current rate of each named group (``name`` key of the param group)."""
        return {g.get("name", str(i)): float(g["lr"]) for i, g in enumerate(self.optimizer.param_groups)}

    def state_dict(self) -> dict:
        return {"step": self.step_index, "iters_per_epoch": self.iters_per_epoch,
                "warmup_epochs": self.warmup_epochs, "drop_epoch": self.drop_epoch, "gamma": self.gamma}

    def load_state_dict(self, state: dict) -> None:
        if int(state["iters_per_epoch"]) != self.iters_per_epoch:
            raise ValueError(
                f"checkpoint was trained with {state['iters_per_epoch']} iterations per epoch, this run has "
                f"{self.iters_per_epoch}: data.pairs_per_epoch and the global batch (train.batch_size x processes x "
                "train.accum_steps) must not change on resume")
        self.apply(int(state["step"]))
