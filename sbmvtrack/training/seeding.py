"""Seeds and RNG isolation of a training run.

Initialisation uses ``train.seed`` on every rank (identical weights); the training-time randomness
(RPM layouts, MVTM masks) uses :func:`rank_seed`, different on every rank; the streams every rank
must share (the SyncBN orientation sub-batches) use :func:`shared_seed`. Data fetching runs inside
:func:`isolated_rng`, so the loader never moves the streams a checkpoint restores.
"""

from __future__ import annotations

import contextlib
import random
from collections.abc import Iterator

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seed the global python, numpy and torch RNGs."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rank_seed(seed: int, rank: int) -> int:
    """A per-rank seed for the training-time randomness (RPM layouts, masks), decorrelated from init."""
    return int(np.random.SeedSequence([seed, rank, 0x5B]).generate_state(1)[0])


def shared_seed(seed: int) -> int:
    """A seed every rank derives alike (the SyncBN orientation stream), unlike :func:`rank_seed`."""
    return int(np.random.SeedSequence([seed, 0x5B, 0x0C]).generate_state(1)[0])


@contextlib.contextmanager
def isolated_rng() -> Iterator[None]:
    """Run data fetching without touching the global RNG streams the model and objective use."""
    py, npy, th = random.getstate(), np.random.get_state(), torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(py)
        np.random.set_state(npy)
        torch.set_rng_state(th)
