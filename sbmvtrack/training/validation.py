"""A validation pass: the objective's losses over the validation pairs, the model in eval mode.

The pairs are the same every pass (epoch 0 of the validation set) and so are the MVTM masks (the
objective's generator is reseeded for the pass and restored after it), so passes compare. The pass
runs with the global RNGs isolated: it never moves the streams the training steps draw from.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import nn

from sbmvtrack.foundation.errors import TrainingError
from sbmvtrack.training.batches import epoch_batches
from sbmvtrack.training.distributed import DistInfo, all_reduce_
from sbmvtrack.training.logger import StepMeter
from sbmvtrack.training.prepare import BatchPlacement
from sbmvtrack.training.seeding import isolated_rng, rank_seed


@contextlib.contextmanager
def _eval_mode(model: nn.Module, objective: nn.Module, seed: int) -> Iterator[None]:
    """Eval mode and the objective's generator at ``seed``; both as they were afterwards."""
    was_training = (model.training, objective.training)
    generator = getattr(objective, "generator", None)
    saved = generator.get_state() if generator is not None else None
    model.eval()
    objective.eval()
    try:
        with isolated_rng():
            if generator is not None:
                generator.manual_seed(seed)
            yield
    finally:
        if generator is not None:
            generator.set_state(saved)
        model.train(was_training[0])
        objective.train(was_training[1])


@torch.no_grad()
def validation_losses(model: nn.Module, objective: nn.Module, loader: torch.utils.data.DataLoader,
                      placement: BatchPlacement, seed: int, info: DistInfo) -> tuple[dict[str, float], int]:
    """The mean of each objective statistic over every rank's validation batches, and their number."""
    meter, sums, batches = StepMeter(placement.device), None, 0
    with _eval_mode(model, objective, rank_seed(seed + 1, info.rank)):
        for batch in epoch_batches(loader, getattr(loader, "dataset", None), 0, 0):
            with placement.autocast():
                _, stats = objective(model, placement.batch(batch))
            vec = meter.stats_vector(stats)
            sums = vec if sums is None else sums + vec
            batches += 1
    if sums is None:
        raise TrainingError("the validation loader gave no batch (data.val_pairs < one batch per process?)")
    count = torch.full((1,), float(batches), dtype=sums.dtype, device=sums.device)
    total = all_reduce_(torch.cat([sums, count]), info).tolist()  # one collective, one host read
    return {k: total[i] / total[-1] for i, k in enumerate(meter.keys)}, int(total[-1])
