"""The training-pair dataset and its DataLoader.

``TrackingPairDataset`` is map-style with ``len == pairs_per_epoch``. Item ``i`` of epoch ``e`` is a
deterministic function of ``(seed, e, i)`` (its own ``numpy`` generator), so the result does not
depend on the number of workers or processes.

Epochs and workers: :class:`EpochSampler` yields ``(epoch, index)`` keys, so the epoch travels with
each index to the worker that loads it. Loader workers can therefore be persistent (started once,
their sequence caches kept across epochs) and still load the epoch the trainer asks for; the
sampler gives each rank its share of the epoch (rank, rank + W, ...) and can start part-way into it
(a resumed epoch), also without restarting workers. A plain integer index still works and uses the
epoch of the last ``set_epoch`` (in the process that calls ``__getitem__``).

Per item: a dataset is drawn by ratio, then a sequence uniformly, then frames causally
(sampler.py); unreadable images or a rejected crop (processing.py) move on to a fresh draw from
the same generator.
"""

from __future__ import annotations

import logging
import random
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from functools import partial

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset, Sampler

from sbmvtrack.foundation.config.schema import DataConfig, ModelConfig
from sbmvtrack.foundation.paths import resolve_root
from sbmvtrack.foundation.runtime import init_worker, share_cores_with_workers, single_thread_opencv

from .datasets import DATASET_NAMES, AnnotationError, Sequence, SequenceDataset, build_dataset
from .images import ImageReader
from .procedural import SceneSource, build_source
from .processing import build_training_sample
from .sampler import dataset_probabilities, sample_frame_ids

log = logging.getLogger("sbmvtrack.data")

MAX_ATTEMPTS = 100  # fresh draws per item before giving up with an error
SEQUENCE_CACHE = 2048  # sequences kept per process (annotations and frame lists)


class TrackingPairDataset(Dataset):
    """Training samples (Z1, Z2, X) drawn from several sequence datasets by ratio.

    ``data_cfg`` gives the pairs per epoch, the frame gap, the augmentation and the bad-image rate
    (its ``datasets`` are not read: the opened ``datasets`` are), ``model_cfg`` the crop geometry.
    """

    def __init__(
        self,
        datasets: list[SequenceDataset | SceneSource],
        ratios: list[float],
        data_cfg: DataConfig,
        model_cfg: ModelConfig,
        seed: int,
    ) -> None:
        if not datasets:
            raise ValueError("no training datasets: data.datasets and data.generators are empty")
        if len(ratios) != len(datasets):
            raise ValueError(f"{len(datasets)} datasets but {len(ratios)} ratios")
        self.datasets = datasets
        self.probabilities = dataset_probabilities(ratios)
        self.names = [[] if isinstance(ds, SceneSource) else ds.sequence_names() for ds in datasets]
        for ds, names in zip(datasets, self.names, strict=True):
            if not names and not isinstance(ds, SceneSource):
                raise ValueError(f"training dataset '{ds.name}' at {ds.root} has no sequences")
        self.data_cfg, self.model_cfg = data_cfg, model_cfg
        self.pairs_per_epoch = data_cfg.pairs_per_epoch
        self.max_gap = data_cfg.max_gap
        self.seed = seed
        self.epoch = 0
        self.images = ImageReader(data_cfg.max_bad_image_rate)
        self._cache: OrderedDict[tuple[int, int], Sequence | None] = OrderedDict()

    def __len__(self) -> int:
        return self.pairs_per_epoch

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def generator(self, index: int, epoch: int | None = None) -> np.random.Generator:
        epoch = self.epoch if epoch is None else epoch
        return np.random.default_rng(np.random.SeedSequence([self.seed, epoch, int(index)]))

    def _sequence(self, d: int, s: int) -> Sequence | None:
        key = (d, s)
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        try:
            seq = self.datasets[d].get_sequence(self.names[d][s])
        except (AnnotationError, OSError) as err:
            log.warning("skipping sequence %s of %s: %s", self.names[d][s], self.datasets[d].name, err)
            seq = None
        self._cache[key] = seq
        if len(self._cache) > SEQUENCE_CACHE:
            self._cache.popitem(last=False)
        return seq

    def _draw(self, rng: np.random.Generator) -> dict[str, np.ndarray] | None:
        """A training pair; with ``data.negative_prob``, a share of them with another sequence's templates."""
        key, sample = self._pair(rng)
        if sample is None or self.data_cfg.negative_prob <= 0:
            return sample
        negative = rng.random() < self.data_cfg.negative_prob
        if negative:
            other_key, other = self._pair(rng)
            if other is None or (other_key == key and key[1] >= 0):  # the same sequence: a positive pair
                return None
            sample.update({k: v for k, v in other.items() if k.startswith(("z1", "z2"))})
        sample["negative"] = np.array(negative)
        return sample

    def _pair(self, rng: np.random.Generator) -> tuple[tuple[int, int], dict[str, np.ndarray] | None]:
        """(dataset, sequence) drawn and its pair (None when rejected)."""
        d = int(rng.choice(len(self.datasets), p=self.probabilities))
        if isinstance(self.datasets[d], SceneSource):  # a procedural scene: its frames are drawn, not read
            scene = self.datasets[d].draw(rng)
            if scene is None:
                return (d, -1), None
            return (d, -1), build_training_sample(*scene, self.data_cfg, self.model_cfg, rng)
        s = int(rng.integers(len(self.names[d])))
        seq = self._sequence(d, s)
        if seq is None:
            return (d, s), None
        ids = sample_frame_ids(seq.visible, self.max_gap, rng, self.datasets[d].is_video)
        if ids is None:
            return (d, s), None
        loaded = {i: self.images.read(seq.frames[i]) for i in sorted(set(ids))}
        if any(img is None for img in loaded.values()):
            return (d, s), None
        return (d, s), build_training_sample([loaded[i] for i in ids], [seq.boxes[i] for i in ids],
                                             self.data_cfg, self.model_cfg, rng)

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        """Item ``index`` of ``epoch`` for a key ``(epoch, index)``; a bare index uses ``self.epoch``."""
        epoch, index = (int(key[0]), int(key[1])) if isinstance(key, tuple) else (self.epoch, int(key))
        if not 0 <= index < self.pairs_per_epoch:
            raise IndexError(index)
        rng = self.generator(index, epoch)
        for _ in range(MAX_ATTEMPTS):
            sample = self._draw(rng)
            if sample is not None:
                return {k: torch.from_numpy(v) for k, v in sample.items()}
        raise RuntimeError(
            f"no valid training pair after {MAX_ATTEMPTS} draws for item {index} (epoch {epoch}); "
            "check the datasets with `sbmvtrack data verify` (visible frames, image files)"
        )


class EpochSampler(Sampler):
    """``(epoch, index)`` keys of this rank's share of an epoch: indices ``rank, rank + W, ...``.

    ``num_items`` (per rank) defaults to ``len(dataset) // world_size``; ``set_epoch(e, skip)`` selects
    the epoch and drops its first ``skip`` keys (a resumed epoch). The order is fixed: every item is
    already random through its index.
    """

    skips_ahead = True  # the trainer starts a resumed epoch through set_epoch(epoch, skip)

    def __init__(self, dataset_len: int, rank: int = 0, world_size: int = 1, num_items: int | None = None) -> None:
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} is outside a world of {world_size}")
        self.rank, self.world_size = rank, world_size
        self.num_items = dataset_len // world_size if num_items is None else int(num_items)
        if self.num_items * world_size > dataset_len:
            raise ValueError(f"{self.num_items} items per rank x {world_size} ranks > {dataset_len} items")
        self.epoch, self.skip = 0, 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.epoch, self.skip = int(epoch), int(skip)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        for i in range(self.skip, self.num_items):
            yield self.epoch, self.rank + i * self.world_size

    def __len__(self) -> int:
        return max(0, self.num_items - self.skip)


def build_train_dataset(
    data_cfg: DataConfig, model_cfg: ModelConfig, seed: int, paths_file: str | None = None
) -> TrackingPairDataset:
    """The training-pair dataset of ``data_cfg.datasets`` (roots from the spec or the paths file) and
    ``data_cfg.generators``, cut with ``model_cfg``'s crop geometry."""
    datasets, ratios = [], []
    for spec in data_cfg.datasets:
        root = resolve_root(spec.name, spec.root, paths_file, known=DATASET_NAMES)
        kw = {"chunks": spec.chunks} if spec.chunks is not None else {}
        datasets.append(build_dataset(spec.name, root, split=spec.split, **kw))
        ratios.append(spec.ratio)
    for gen in data_cfg.generators:
        datasets.append(build_source(gen.name))
        ratios.append(gen.ratio)
    return TrackingPairDataset(datasets, ratios, data_cfg, model_cfg, seed)


def _worker_init(seed: int, rank: int, worker_id: int) -> None:
    # One torch and one OpenCV thread per worker (a forked worker inherits the parent's 1 OpenCV
    # thread set in build_train_loader: reconfiguring an inherited OpenCV pool can deadlock).
    init_worker(1)
    # Items carry their own generators; the global ones are seeded anyway for any library use.
    worker_seed = (seed * 1000003 + rank * 1009 + worker_id) % 2**32
    random.seed(worker_seed)
    np.random.seed(worker_seed)
    torch.manual_seed(worker_seed)


@dataclass(frozen=True)
class LoaderSettings:
    """How the training pairs are batched and fed: per process, per rank."""

    batch_size: int  # per process
    num_workers: int = 0
    seed: int = 0
    rank: int = 0
    world_size: int = 1
    num_items: int | None = None  # keys per epoch on this rank (default: its share of the dataset)
    persistent_workers: bool = True  # with num_workers > 0
    pin_memory: bool = False  # for CUDA: the copy to the GPU runs asynchronously
    prefetch_factor: int = 4  # batches each worker prepares ahead


def build_train_loader(dataset: TrackingPairDataset, settings: LoaderSettings) -> DataLoader:
    """DataLoader over ``dataset`` with a *per-process* batch.

    The :class:`EpochSampler` gives this rank ``settings.num_items`` keys per epoch; call
    ``loader.sampler.set_epoch(e, skip)`` before each epoch.
    """
    batch_size, num_workers, seed, rank = settings.batch_size, settings.num_workers, settings.seed, settings.rank
    sampler = EpochSampler(len(dataset), rank, settings.world_size, settings.num_items)
    generator = torch.Generator()
    generator.manual_seed(seed + rank)
    if num_workers > 0:  # the main process leaves a core to each worker; workers inherit 1 OpenCV thread
        share_cores_with_workers(num_workers)
        single_thread_opencv()
    extra = ({"prefetch_factor": settings.prefetch_factor, "persistent_workers": settings.persistent_workers}
             if num_workers > 0 else {})
    return DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        num_workers=num_workers,
        worker_init_fn=partial(_worker_init, seed, rank),
        generator=generator,
        drop_last=True,
        pin_memory=settings.pin_memory,
        **extra,
    )
