"""The sequence abstraction every dataset reader implements (training sets and benchmarks alike)."""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sbmvtrack.data.boxtext import AnnotationError
from sbmvtrack.foundation.errors import SbmvtrackError


class DatasetLayoutError(SbmvtrackError, FileNotFoundError):
    """The folder given as a dataset root does not have that dataset's on-disk layout."""


class DatasetChoiceError(SbmvtrackError, ValueError):
    """An unknown dataset name, split or sequence name."""


@dataclass
class Sequence:
    """One video (or one image, for image datasets).

    ``boxes`` is an (N, 4) float64 array of x, y, w, h in pixels (0-based top-left corner), NaN
    where the dataset marks the target absent. ``visible`` is an (N,) bool array built by the
    dataset's own visibility rule.
    """

    name: str
    frames: list[str]
    boxes: np.ndarray
    visible: np.ndarray
    dataset: str = ""
    attributes: dict[str, bool] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)
        self.visible = np.asarray(self.visible, dtype=bool).reshape(-1)
        if not (len(self.frames) == len(self.boxes) == len(self.visible)):
            raise AnnotationError(
                f"sequence '{self.name}': {len(self.frames)} frames, {len(self.boxes)} boxes and "
                f"{len(self.visible)} visibility flags"
            )

    def __len__(self) -> int:
        return len(self.frames)


class SequenceDataset(ABC):
    """A dataset is a named, ordered collection of sequences read lazily from ``root``.

    A reader sets ``_names`` when it opens, and ``frame_dir`` where its layout keeps one frame folder
    per sequence in one folder; a reader whose names or missing files follow other rules overrides
    :meth:`sequence_names` / :meth:`missing_entries`.
    """

    name: str = ""
    is_video: bool = True
    # Which on-disk layout was found under ``root`` (readers that accept several set it when they open).
    layout: str = "standard"
    _names: list[str]  # the sequence names, in their stable order
    frame_dir: Path | None = None  # <frame_dir>/<name>/ holds each sequence's frames

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            what = "is not a folder" if self.root.exists() else "does not exist"
            raise DatasetLayoutError(f"{self.name}: dataset root {what}: {self.root}")

    def sequence_names(self) -> list[str]:
        """Names of the sequences, in a stable order (a copy: the caller may change it)."""
        return list(self._names)

    @abstractmethod
    def get_sequence(self, name: str) -> Sequence:
        """Read one sequence."""

    def missing_entries(self) -> list[str]:
        """Files the layout promises but that are absent (e.g. table entries without annotation)."""
        if self.frame_dir is None:
            return []
        return missing_frame_folders(self.frame_dir, self._names)

    def __len__(self) -> int:
        return len(self.sequence_names())

    def __iter__(self) -> Iterator[Sequence]:
        for name in self.sequence_names():
            yield self.get_sequence(name)

    def __getitem__(self, index: int | str) -> Sequence:
        if isinstance(index, str):
            return self.get_sequence(index)
        return self.get_sequence(self.sequence_names()[index])


def missing_frame_folders(frame_dir: Path, names: list[str]) -> list[str]:
    """``frame_dir/<name>/`` of every annotated sequence whose frame folder is absent."""
    return [f"{frame_dir / n}/" for n in names if not (frame_dir / n).is_dir()]


_DIGITS = re.compile(r"(\d+)")


def select_names(names: list[str], wanted: list[str] | None) -> tuple[list[str], list[str]]:
    """(the ``wanted`` names in ``names``' order, or all of ``names`` when none is wanted; the wanted names
    that ``names`` lacks, in ``wanted``'s order) of a `--sequences` selection."""
    if not wanted:
        return list(names), []
    known, chosen = set(names), set(wanted)
    return [n for n in names if n in chosen], [n for n in wanted if n not in known]


def numeric_sort_key(path: str | Path) -> tuple:
    """Sort key that orders 'img2.jpg' before 'img10.jpg' (frames are always sorted numerically)."""
    parts = _DIGITS.split(Path(path).name)
    return tuple(int(p) if p.isdigit() else p for p in parts)
