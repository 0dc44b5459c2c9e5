"""COCO 2017 as a tracking set: ``annotations/instances_<split>2017.json`` with the images in
``<split>2017/`` (as the COCO zips unpack; layout ``coco``) or in ``images/<split>2017/`` (the layout
OSTrack's and pytracking's COCO readers expect; layout ``images``).

Every non-crowd object annotation is a one-frame sequence named by its annotation id; the
training sampler uses that one image for all three views.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from sbmvtrack.data.boxtext import AnnotationError

from .base import DatasetLayoutError, Sequence, SequenceDataset


class COCO(SequenceDataset):
    name = "coco"
    is_video = False

    def __init__(self, root: str | Path, split: str | None = "train", year: int = 2017) -> None:
        super().__init__(root)
        split = split or "train"
        name = split if re.fullmatch(r"[a-z]+\d{4}", split) else f"{split}{year}"  # 'train' or 'train2017'
        self.ann_file = self.root / "annotations" / f"instances_{name}.json"
        if not self.ann_file.is_file():
            raise DatasetLayoutError(f"coco: expected annotations/instances_{name}.json under {self.root}")
        found = next((d for d in (Path(name), Path("images") / name) if (self.root / d).is_dir()), None)
        if found is None:
            raise DatasetLayoutError(f"coco: expected the image folder {name}/ or images/{name}/ under {self.root}")
        self.image_dir = self.root / found
        self.layout = f"{'images' if found.parent.name else 'coco'} ({found.as_posix()}/ + {self.ann_file.name})"
        self._names: list[str] | None = None
        self._load()

    def _load(self) -> None:
        try:
            with open(self.ann_file, encoding="utf-8") as f:
                data = json.load(f)
        except json.JSONDecodeError as err:
            raise AnnotationError(f"{self.ann_file}: invalid JSON: {err}") from err
        files = {img["id"]: img["file_name"] for img in data.get("images", [])}
        ids, image_files, boxes = [], [], []
        for ann in data.get("annotations", []):
            if ann.get("iscrowd", 0):
                continue
            bbox = ann.get("bbox")
            if not isinstance(bbox, list) or len(bbox) != 4 or ann.get("image_id") not in files:
                raise AnnotationError(
                    f"{self.ann_file}: annotation id {ann.get('id')} has a bad bbox or an unknown image_id"
                )
            ids.append(int(ann["id"]))
            image_files.append(files[ann["image_id"]])
            boxes.append(bbox)
        # Compact arrays rather than the JSON tree: the reader is copied into every loader worker.
        self._ids = np.asarray(ids, dtype=np.int64)
        self._files = image_files
        self._boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        self._index = {int(i): k for k, i in enumerate(self._ids)}

    def sequence_names(self) -> list[str]:
        if self._names is None:
            self._names = [str(i) for i in self._ids]
        return list(self._names)

    def __len__(self) -> int:
        return len(self._ids)

    def get_sequence(self, name: str) -> Sequence:
        k = self._index[int(name)]
        box = self._boxes[k : k + 1]
        visible = np.array([box[0, 2] > 0 and box[0, 3] > 0])
        return Sequence(name, [str(self.image_dir / self._files[k])], box, visible, dataset=self.name)
