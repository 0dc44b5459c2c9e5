"""Dataset readers, one per on-disk layout, and the name -> reader registry.

``build_dataset(name, root, split=None, **kw)`` returns a :class:`SequenceDataset`. Names:

- training sets: ``lasot`` (a split is required: ``train`` or ``test``), ``got10k`` (splits ``train``,
  ``val``, ``test`` and OSTrack's ``vottrain`` / ``votval``), ``trackingnet`` (``chunks=[...]``), ``coco``;
- benchmarks: ``uav123``, ``uav123_10fps``, ``uav20l``, ``uavdt``, ``visdrone2018`` (alias
  ``visdrone2019``), ``uavtrack112``, ``uavtrack112_l``;
- the synthetic benchmark of ``sbmvtrack data synth OUT``: ``synthetic`` (root ``OUT/test``, UAV123
  layout) and ``synthetic_train`` (root ``OUT`` or ``OUT/train``; it is the GOT-10k reader on the
  ``train`` split).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from .base import AnnotationError, DatasetLayoutError, Sequence, SequenceDataset
from .coco import COCO
from .got10k import GOT10k
from .lasot import LaSOT
from .trackingnet import TrackingNet
from .uav123 import UAV20L, UAV123, SyntheticUAV, UAV123_10fps
from .uavdt import UAVDT
from .uavtrack112 import UAVTrack112, UAVTrack112L
from .visdrone import VisDroneSOT


def _with_split(cls: type, default: str | None) -> Callable[..., SequenceDataset]:
    def build(root: str | Path, split: str | None = None, **kw) -> SequenceDataset:
        return cls(root, split=split if split is not None else default, **kw)

    return build


def _no_split(cls: type) -> Callable[..., SequenceDataset]:
    def build(root: str | Path, split: str | None = None, **kw) -> SequenceDataset:
        if split not in (None, "", "test"):
            raise ValueError(f"{cls.name}: has no split '{split}' (a benchmark is one test set)")
        return cls(root, **kw)

    return build


def _synthetic_train(root: str | Path, split: str | None = None, **kw) -> SequenceDataset:
    ds = GOT10k(root, split=split or "train", **kw)
    ds.name = "synthetic_train"
    return ds


_BUILDERS: dict[str, Callable[..., SequenceDataset]] = {
    "lasot": _with_split(LaSOT, None),
    "got10k": _with_split(GOT10k, "train"),
    "trackingnet": _with_split(TrackingNet, "train"),
    "coco": _with_split(COCO, "train"),
    "uav123": _no_split(UAV123),
    "uav123_10fps": _no_split(UAV123_10fps),
    "uav20l": _no_split(UAV20L),
    "uavdt": _no_split(UAVDT),
    "visdrone2018": _no_split(VisDroneSOT),
    "visdrone2019": _no_split(VisDroneSOT),
    "uavtrack112": _no_split(UAVTrack112),
    "uavtrack112_l": _no_split(UAVTrack112L),
    "synthetic": _no_split(SyntheticUAV),
    "synthetic_train": _synthetic_train,
}

DATASET_NAMES: list[str] = list(_BUILDERS)


def build_dataset(name: str, root: str | Path, split: str | None = None, **kw) -> SequenceDataset:
    """Open dataset ``name`` at ``root``; a wrong layout, or a root without one sequence of the
    dataset (e.g. ``uav123`` on another benchmark's folder), raises :class:`DatasetLayoutError`."""
    key = name.lower()
    if key not in _BUILDERS:
        raise ValueError(f"unknown dataset '{name}' (known: {', '.join(DATASET_NAMES)})")
    ds = _BUILDERS[key](root, split=split, **kw)
    if not ds.sequence_names():
        raise DatasetLayoutError(f"{name}: no sequence of {name} under {root}; is this the root of another "
                                 "dataset? (check --dataset and --root)")
    return ds


# The split `sbmvtrack test` / `eval` read where a dataset is also a training set (LaSOT: its test protocol).
BENCHMARK_SPLITS = {"lasot": "test"}


def build_benchmark(name: str, root: str | Path) -> SequenceDataset:
    """Open ``name`` as a benchmark: its test split where it has several (see ``BENCHMARK_SPLITS``)."""
    return build_dataset(name, root, split=BENCHMARK_SPLITS.get(name.lower()))


__all__ = [
    "BENCHMARK_SPLITS", "DATASET_NAMES", "AnnotationError", "DatasetLayoutError", "Sequence", "SequenceDataset",
    "build_benchmark", "build_dataset",
]
