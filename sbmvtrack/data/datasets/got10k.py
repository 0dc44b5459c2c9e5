"""GOT-10k: ``<root>/{train,val,test}/GOT-10k_<Split>_%06d/%08d.jpg`` with ``list.txt`` (sequence
names) and, per sequence, ``groundtruth.txt``, ``absence.label``, ``cover.label`` and ``meta_info.ini``.

A frame is visible when it is not absent, its cover level is > 0 and w > 0, h > 0. The test split
only annotates its first frame; the other frames get NaN boxes. ``root`` may be the folder holding
the split folders or a split folder itself (the one holding ``list.txt``).

Splits: ``train``, ``val`` and ``test`` are the official folders. ``vottrain`` (7086 sequences) and
``votval`` (1249) are subsets of ``train`` selected as OSTrack and pytracking select them: by
0-based position in ``train/list.txt``, from the index lists shipped in ``sbmvtrack/data/splits/``
(see the README there for their source). The 1000 positions in neither list are the sequences the
VOT challenge rules exclude from training.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

import numpy as np

from sbmvtrack.data.boxtext import AnnotationError, read_boxes, read_flags

from .base import DatasetLayoutError, Sequence, SequenceDataset
from .textfiles import FrameCountError, list_images, numbered_frames, valid_boxes

# split name -> index file in sbmvtrack/data/splits/ (positions into the train/list.txt).
POSITION_SPLITS = {"vottrain": "got10k_vot_train_split.txt", "votval": "got10k_vot_val_split.txt"}


def read_split_positions(split: str) -> list[int]:
    """The 0-based ``list.txt`` positions of a shipped position split (``vottrain`` / ``votval``), in file order."""
    source = resources.files("sbmvtrack.data") / "splits" / POSITION_SPLITS[split]
    positions = []
    for lineno, line in enumerate(source.read_text(encoding="utf-8").splitlines(), start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        if not text.isdigit():
            raise AnnotationError(f"{source}:{lineno}: '{text}' is not a list.txt position")
        positions.append(int(text))
    return positions


class GOT10k(SequenceDataset):
    name = "got10k"

    def __init__(self, root: str | Path, split: str | None = "train") -> None:
        super().__init__(root)
        split = split or "train"
        folder = "train" if split in POSITION_SPLITS else split
        if (self.root / folder).is_dir():
            self.base = self.root / folder
        elif (self.root / "list.txt").is_file():
            self.base = self.root
        else:
            raise DatasetLayoutError(
                f"{self.name}: expected {folder}/list.txt (or {folder}/GOT-10k_*/groundtruth.txt) under {self.root}"
            )
        self._names = self._read_names()
        if not self._names:
            raise DatasetLayoutError(f"{self.name}: expected GOT-10k_*/groundtruth.txt under {self.base}")
        self.layout = f"split folder {self.base.name}/"
        if split in POSITION_SPLITS:
            self._names = self._select_positions(split)
            self.layout += f", split '{split}': {len(self._names)} positions of its list.txt (OSTrack data_specs)"

    def _read_names(self) -> list[str]:
        listing = self.base / "list.txt"
        if listing.is_file():
            with open(listing, encoding="utf-8-sig") as f:
                return [line.strip() for line in f if line.strip()]
        return sorted(
            e.name for e in os.scandir(self.base) if e.is_dir() and (Path(e.path) / "groundtruth.txt").is_file()
        )

    def _select_positions(self, split: str) -> list[str]:
        """Positions index list.txt itself (its order), never a folder listing."""
        listing = self.base / "list.txt"
        if not listing.is_file():
            raise DatasetLayoutError(f"{self.name}: split '{split}' selects by position in {listing}, which is missing")
        positions = read_split_positions(split)
        if max(positions) >= len(self._names):
            raise DatasetLayoutError(
                f"{self.name}: split '{split}' needs the full GOT-10k training list (9335 names; its positions "
                f"go up to {max(positions)}), but {listing} has {len(self._names)}"
            )
        return [self._names[i] for i in positions]

    def missing_entries(self) -> list[str]:
        return [str(self.base / n / "groundtruth.txt") for n in self._names
                if not (self.base / n / "groundtruth.txt").is_file()]

    def get_sequence(self, name: str) -> Sequence:
        folder = self.base / name
        gt = folder / "groundtruth.txt"
        if not gt.is_file():
            raise AnnotationError(f"{self.name}: {name} is in list.txt but {gt} is missing")
        boxes = read_boxes(gt)
        # Training sequences: names from the %08d.jpg pattern; the test split needs the listing for its length.
        frames = (numbered_frames(folder, len(boxes), "{:08d}.jpg") if len(boxes) > 1 else None) or list_images(folder)
        if len(boxes) == 1 and len(frames) > 1:  # test split: only the first frame is annotated
            boxes = np.vstack([boxes, np.full((len(frames) - 1, 4), np.nan)])
        if len(frames) != len(boxes):  # one row per frame (the test split's single row is expanded above)
            raise FrameCountError(f"{folder}: {len(frames)} images, but {gt} has {len(boxes)} rows",
                                  len(boxes), len(frames))
        visible = valid_boxes(boxes)
        for fname, rule in (("absence.label", lambda v: v == 0), ("cover.label", lambda v: v > 0)):
            path = folder / fname
            if path.is_file():
                values = read_flags(path)
                if len(values) != len(boxes):
                    raise AnnotationError(f"{path}: {len(values)} labels, but {gt} has {len(boxes)} rows")
                visible &= rule(values)
        return Sequence(name, frames, boxes, visible, dataset=self.name)
