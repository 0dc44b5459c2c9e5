"""Dataset readers, one per on-disk layout, and the name -> reader registry.

``build_dataset(name, root, split=None, **kw)`` returns a :class:`SequenceDataset`. Names:

- training sets: ``lasot`` (a split is required: ``train`` or ``test``), ``got10k`` (splits ``train``,
  ``val``, ``test`` and OSTrack's ``vottrain`` / ``votval``), ``trackingnet`` (``chunks=[...]``), ``coco``;
- benchmarks: ``uav123``, ``uav123_10fps``, ``uav20l``, ``uavdt``, ``visdrone2018`` (alias
  ``visdrone2019``), ``uavtrack112``, ``uavtrack112_l``;
- the synthetic benchmark of ``sbmvtrack data synth OUT``: ``synthetic`` (root ``OUT/test``, UAV123
  layout) and ``synthetic_train`` (root ``OUT`` or ``OUT/train``; it is the GOT-10k reader on the
  ``train`` split).

The registry is a table of names, so the name lists (the CLI's choices, config validation) are read
without importing a reader (and numpy, before the CLI sets the thread policy); a reader module is
imported when its dataset is built, and the shared names of :mod:`.base` on first use.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sbmvtrack.foundation.config.schema import DATASET_NAMES

if TYPE_CHECKING:
    from .base import SequenceDataset


@dataclass(frozen=True)
class _Reader:
    """Where a dataset's reader class lives and how its split is chosen."""

    module: str  # a module of this package
    cls: str
    benchmark: bool  # one test set, no split
    default_split: str | None = None  # training sets: the split when none is given
    renamed: bool = False  # the dataset keeps the registry's name, not its reader's


_TRAINING = {
    "lasot": _Reader("lasot", "LaSOT", False),
    "got10k": _Reader("got10k", "GOT10k", False, "train"),
    "trackingnet": _Reader("trackingnet", "TrackingNet", False, "train"),
    "coco": _Reader("coco", "COCO", False, "train"),
}
_BENCHMARKS = {
    "uav123": _Reader("uav123", "UAV123", True),
    "uav123_10fps": _Reader("uav123", "UAV123_10fps", True),
    "uav20l": _Reader("uav123", "UAV20L", True),
    "uavdt": _Reader("uavdt", "UAVDT", True),
    "visdrone2018": _Reader("visdrone", "VisDroneSOT", True),
    "visdrone2019": _Reader("visdrone", "VisDroneSOT", True),
    "uavtrack112": _Reader("uavtrack112", "UAVTrack112", True),
    "uavtrack112_l": _Reader("uavtrack112", "UAVTrack112L", True),
    "synthetic": _Reader("uav123", "SyntheticUAV", True),
}
_REGISTRY: dict[str, _Reader] = {
    **_TRAINING, **_BENCHMARKS,
    "synthetic_train": _Reader("got10k", "GOT10k", False, "train", renamed=True),
}

if tuple(_REGISTRY) != DATASET_NAMES:  # the config's choice list and the registry name the same datasets
    raise ImportError(f"dataset registry {tuple(_REGISTRY)} != config.DATASET_NAMES {DATASET_NAMES}")
# One test set each (`sbmvtrack data verify` checks their first-frame boxes).
BENCHMARK_NAMES: list[str] = list(_BENCHMARKS)
# The split `sbmvtrack test` / `eval` read where a dataset is also a training set (LaSOT: its test protocol).
BENCHMARK_SPLITS = {"lasot": "test"}
# What `sbmvtrack test` / `eval` / `energy` accept: the benchmarks, and the training sets read as one.
TESTABLE_NAMES: list[str] = BENCHMARK_NAMES + ["lasot", "got10k"]

_BASE_NAMES = ("AnnotationError", "DatasetLayoutError", "Sequence", "SequenceDataset")


def __getattr__(name: str) -> object:
    if name in _BASE_NAMES:
        from . import base

        return getattr(base, name)
    raise AttributeError(f"module '{__name__}' has no attribute '{name}'")


def _reader_class(reader: _Reader) -> type:
    return getattr(importlib.import_module(f"{__name__}.{reader.module}"), reader.cls)


def _open(key: str, root: str | Path, split: str | None, **kw) -> SequenceDataset:
    reader = _REGISTRY[key]
    cls = _reader_class(reader)
    if reader.benchmark:
        if split not in (None, "", "test"):
            from .base import DatasetChoiceError

            raise DatasetChoiceError(f"{cls.name}: has no split '{split}' (a benchmark is one test set)")
        return cls(root, **kw)
    if reader.renamed:  # synthetic_train: any empty split is the default one
        ds = cls(root, split=split or reader.default_split, **kw)
        ds.name = key
        return ds
    return cls(root, split=split if split is not None else reader.default_split, **kw)


def build_dataset(name: str, root: str | Path, split: str | None = None, **kw) -> SequenceDataset:
    """Open dataset ``name`` at ``root``; a wrong layout, or a root without one sequence of the
    dataset (e.g. ``uav123`` on another benchmark's folder), raises :class:`DatasetLayoutError`."""
    from .base import DatasetChoiceError, DatasetLayoutError

    key = name.lower()
    if key not in _REGISTRY:
        raise DatasetChoiceError(f"unknown dataset '{name}' (known: {', '.join(DATASET_NAMES)})")
    ds = _open(key, root, split, **kw)
    if not ds.sequence_names():
        raise DatasetLayoutError(f"{name}: no sequence of {name} under {root}; is this the root of another "
                                 "dataset? (check --dataset and --root)")
    return ds


def build_benchmark(name: str, root: str | Path) -> SequenceDataset:
    """Open ``name`` as a benchmark: its test split where it has several (see ``BENCHMARK_SPLITS``)."""
    return build_dataset(name, root, split=BENCHMARK_SPLITS.get(name.lower()))


__all__ = [
    "BENCHMARK_NAMES", "BENCHMARK_SPLITS", "DATASET_NAMES", "TESTABLE_NAMES", "AnnotationError", "DatasetLayoutError",
    "Sequence", "SequenceDataset", "build_benchmark", "build_dataset",
]
