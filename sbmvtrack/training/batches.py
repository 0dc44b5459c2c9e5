"""An epoch's batches from a given position (resume part-way through an epoch), moved to the device.

A resumed epoch starts at its first undone batch without reloading the skipped items, and every
fetch runs with the global RNGs isolated (training/seeding.py), so data loading never changes the
random streams of the model and the objective.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from typing import Any

import torch

from sbmvtrack.training.seeding import isolated_rng


class _SkipBatches:
    """A batch sampler that drops the first ``skip`` batches of another (cheap: indices only)."""

    def __init__(self, batch_sampler: Any, skip: int) -> None:
        self.batch_sampler, self.skip = batch_sampler, skip

    def __iter__(self) -> Iterator[list[int]]:
        for i, batch in enumerate(self.batch_sampler):
            if i >= self.skip:
                yield batch

    def __len__(self) -> int:
        return max(0, len(self.batch_sampler) - self.skip)


def epoch_batches(loader: torch.utils.data.DataLoader, dataset: Any, epoch: int, skip: int) -> Iterator[Any]:
    """The batches of ``epoch`` from batch ``skip`` on; a resumed epoch does not reload skipped items.

    A sampler with ``set_epoch(epoch, skip_items)`` (data/loader.py EpochSampler) starts part-way in
    itself, so the loader and its persistent workers are reused; any other loader is rebuilt once
    over a batch sampler that drops the first ``skip`` batches.
    """
    if dataset is not None and hasattr(dataset, "set_epoch"):
        dataset.set_epoch(epoch)
    if getattr(loader.sampler, "skips_ahead", False):
        loader.sampler.set_epoch(epoch, skip * (loader.batch_size or 1))
        skip = 0
    for obj in (loader.sampler, getattr(loader.batch_sampler, "sampler", None)):
        if obj is not None and hasattr(obj, "set_epoch") and not getattr(obj, "skips_ahead", False):
            obj.set_epoch(epoch)
    if skip and loader.batch_sampler is not None:
        kwargs = {"prefetch_factor": loader.prefetch_factor} if loader.num_workers > 0 else {}
        loader = torch.utils.data.DataLoader(
            loader.dataset, batch_sampler=_SkipBatches(loader.batch_sampler, skip), num_workers=loader.num_workers,
            collate_fn=loader.collate_fn, pin_memory=loader.pin_memory, timeout=loader.timeout,
            worker_init_fn=loader.worker_init_fn, multiprocessing_context=loader.multiprocessing_context,
            generator=loader.generator, **kwargs)
        skip = 0
    with isolated_rng():
        it = iter(loader)
    for i in range(sys.maxsize):
        with isolated_rng():
            try:
                batch = next(it)
            except StopIteration:
                return
        if i >= skip:
            yield batch


def to_device(batch: Any, device: torch.device) -> Any:
    """Copy a batch to ``device``; from pinned memory (``pin_memory`` on CUDA) the copy is asynchronous."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(v, device) for v in batch)
    return batch


def release_workers(loader: torch.utils.data.DataLoader) -> None:
    """Stop a loader's persistent workers now rather than whenever the loader is collected."""
    if getattr(loader, "_iterator", None) is not None:
        loader._iterator = None  # noqa: SLF001  (its __del__ shuts the workers down)
