"""What the trainer trains, built from a config: the network, the objective (with its own
training-only parameters), the training set and its loader, and an optional validation loader.

The trainer takes any :data:`ComponentsFactory`, so tests and benchmarks can hand it a stand-in
network and data set; :func:`build_components` is the real pipeline of the config.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from sbmvtrack.foundation.config.loading import derive
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.training import scale
from sbmvtrack.training.distributed import DistInfo

FIRING_INIT_PAIRS = 16  # training pairs the firing-band initialisation calibrates on


@dataclass
class Components:
    """What the trainer trains: the network, the objective (with its own training-only parameters),
    the map-style dataset (``set_epoch``), the loader built on it (``batch_size`` pairs per process)
    and, optionally, a validation loader (run once per epoch end)."""

    model: nn.Module
    objective: nn.Module
    dataset: Any
    loader: torch.utils.data.DataLoader
    val_loader: torch.utils.data.DataLoader | None = None


ComponentsFactory = Callable[[Config, "str | None", DistInfo, int], Components]


def build_components(cfg: Config, paths_file: str | None, info: DistInfo, batch_per_rank: int) -> Components:
    """The real network, objective and data pipeline of the config."""
    from sbmvtrack.data.loader import LoaderSettings, build_train_dataset, build_train_loader
    from sbmvtrack.losses.objective import build_objective
    from sbmvtrack.models import build_model, firing_init

    model = build_model(cfg.model)
    dataset = build_train_dataset(cfg.data, cfg.model, cfg.train.seed, paths_file)
    if cfg.train.init_from:  # a second stage: every weight from the first stage's checkpoint
        from sbmvtrack.training.init_weights import start_from_checkpoint

        start_from_checkpoint(model, cfg.train.init_from, cfg.model)
    elif firing_init.applies(cfg.model):  # the same pairs on every rank, so ranks stay identical
        firing_init.init_firing_band(model, calibration_views(dataset, FIRING_INIT_PAIRS))
        model.train()
    objective = build_objective(cfg.loss, model)
    d, world = cfg.data, info.world_size
    pin = info.device.type == "cuda"
    plan = scale.plan_batches(cfg.train, d.pairs_per_epoch, world)
    # Exactly the pairs the epoch's optimizer steps use, so the workers prepare no batch that is dropped.
    per_rank = plan.iters_per_epoch * plan.accum_steps * batch_per_rank
    feed = LoaderSettings(batch_per_rank, d.num_workers, cfg.train.seed, info.rank, world, num_items=per_rank,
                          persistent_workers=d.persistent_workers, pin_memory=pin, prefetch_factor=d.prefetch_factor)
    loader = build_train_loader(dataset, feed)
    val_loader = None
    if d.val_datasets:
        val_cfg = derive(d, {"datasets": d.val_datasets, "pairs_per_epoch": d.val_pairs}, "data")
        val_set = build_train_dataset(val_cfg, cfg.model, cfg.train.seed + 1, paths_file)
        # Validation runs once per epoch: its workers are started for the pass and not kept.
        val_feed = dataclasses.replace(feed, seed=cfg.train.seed + 1, num_items=None, persistent_workers=False)
        val_loader = build_train_loader(val_set, val_feed)
    return Components(model, objective, dataset, loader, val_loader)


def calibration_views(dataset: Any, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(z1, z2, x) of the first ``n`` training pairs of epoch 0 (a deterministic batch)."""
    items = [dataset[i] for i in range(min(n, len(dataset)))]
    return tuple(torch.stack([it[k] for it in items]) for k in ("z1", "z2", "x"))
