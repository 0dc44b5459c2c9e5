"""TrackingNet: ``TRAIN_<k>/anno/<video>.txt`` (comma-separated x,y,w,h) and the frames
``TRAIN_<k>/frames/<video>/<i>.jpg`` (0-based, not zero-padded: sorted numerically).

``chunks`` selects which ``TRAIN_<k>`` folders are read (default: every one present, k = 0..11);
``split='test'`` reads the ``TEST`` chunk instead (first frame annotated, the rest NaN).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sbmvtrack.data.boxtext import read_boxes

from .base import DatasetLayoutError, Sequence, SequenceDataset
from .textfiles import list_images, match_frames, valid_boxes


class TrackingNet(SequenceDataset):
    name = "trackingnet"

    def __init__(self, root: str | Path, split: str | None = "train", chunks: list[int] | None = None) -> None:
        super().__init__(root)
        if split == "test":
            folders = ["TEST"]
        elif chunks is None:
            folders = [f"TRAIN_{k}" for k in range(12) if (self.root / f"TRAIN_{k}" / "anno").is_dir()]
        else:
            folders = [f"TRAIN_{k}" for k in chunks]
        for folder in folders:
            if not (self.root / folder / "anno").is_dir():
                raise DatasetLayoutError(f"trackingnet: expected {folder}/anno/*.txt under {self.root}")
        self._names = []
        for folder in folders:
            videos = sorted(p.stem for p in (self.root / folder / "anno").glob("*.txt"))
            self._names.extend(f"{folder}/{v}" for v in videos)
        if not self._names:
            raise DatasetLayoutError(f"trackingnet: expected TRAIN_<k>/anno/*.txt under {self.root}")

    def get_sequence(self, name: str) -> Sequence:
        chunk, video = name.split("/", 1)
        gt = self.root / chunk / "anno" / f"{video}.txt"
        boxes = read_boxes(gt)
        folder = self.root / chunk / "frames" / video
        if chunk == "TEST" and len(boxes) == 1:  # the test chunk only annotates the first frame
            frames = list_images(folder)
            boxes = np.vstack([boxes, np.full((max(0, len(frames) - 1), 4), np.nan)])
        frames = match_frames(folder, len(boxes), gt, pattern="{}.jpg", start=0)
        return Sequence(name, frames, boxes, valid_boxes(boxes), dataset=self.name)
