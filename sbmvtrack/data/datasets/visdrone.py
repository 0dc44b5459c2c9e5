"""VisDrone2018-SOT test-dev (VisDrone2019-SOT test-dev is the same 35 sequences):
frames ``sequences/<seq>/img%07d.jpg`` and annotations ``annotations/<seq>.txt`` with 4 columns x,y,w,h.

A 10-column file is a VisDrone *MOT* annotation (a common mix-up) and gets an error that says so.
"""

from __future__ import annotations

from pathlib import Path

from sbmvtrack.data.boxtext import AnnotationError, read_table

from .base import DatasetLayoutError, Sequence, SequenceDataset
from .textfiles import match_frames, valid_boxes

MOT_COLUMNS = "frame,target_id,x,y,w,h,score,category,truncation,occlusion"


class VisDroneSOT(SequenceDataset):
    name = "visdrone2018"

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self.anno_dir = self.root / "annotations"
        self.frame_dir = self.root / "sequences"
        if not any(self.anno_dir.glob("*.txt")) or not self.frame_dir.is_dir():
            raise DatasetLayoutError(f"{self.name}: expected annotations/*.txt and sequences/<seq>/ under {self.root}")
        self._names = sorted(p.stem for p in self.anno_dir.glob("*.txt"))

    def get_sequence(self, name: str) -> Sequence:
        gt = self.anno_dir / f"{name}.txt"
        table = read_table(gt)
        if table.shape[1] == 10:
            raise AnnotationError(
                f"{gt}: 10 columns ({MOT_COLUMNS}) is the VisDrone MOT annotation format; the SOT "
                "benchmark needs the 4-column x,y,w,h files of VisDrone2018/2019-SOT (annotations/<seq>.txt)"
            )
        if len(table) and table.shape[1] != 4:
            raise AnnotationError(f"{gt}: expected 4 columns x,y,w,h, got {table.shape[1]}")
        boxes = table.reshape(-1, 4)
        frames = match_frames(self.frame_dir / name, len(boxes), gt)
        return Sequence(name, frames, boxes, valid_boxes(boxes), dataset=self.name)
