"""UAVTrack112: frames ``data_seq/<seq>/``, annotations ``anno/<seq>.txt`` (comma, tab or space
separated; sequence names may contain spaces) and attributes ``att/<seq>.txt`` (13 flags).

UAVTrack112_L is the 45-sequence long-term subset: annotations ``anno_l/<seq>.txt`` with frames in
``data_seq/<seq>/`` (attributes from ``att_l/`` when present, else ``att/``).
"""

from __future__ import annotations

from pathlib import Path

from sbmvtrack.data.boxtext import AnnotationError, read_boxes, read_flags

from .base import DatasetLayoutError, Sequence, SequenceDataset
from .textfiles import match_frames, valid_boxes

# The 13 flags of att/<seq>.txt, in file order, as the benchmark's own README states it
# (vision4robotics/SiamAPN, UAVTrack112/README.md): Fast Motion, Low Resolution, Long-term Tracking,
# Aspect Ratio Change, Scale Variation, Partial Occlusion, Full Occlusion, Camera Motion, Out-of-View,
# Illumination Variation, Low Illumination, Viewpoint Change, Similar Object.
UAVTRACK112_ATTRIBUTES = ["FM", "LR", "LT", "ARC", "SV", "POC", "FOC", "CM", "OV", "IV", "LI", "VC", "SOB"]


class UAVTrack112(SequenceDataset):
    name = "uavtrack112"
    anno_subdir = "anno"
    att_subdirs: tuple[str, ...] = ("att",)

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self.anno_dir = self.root / self.anno_subdir
        self.frame_dir = self.root / "data_seq"
        if not any(self.anno_dir.glob("*.txt")):
            raise DatasetLayoutError(f"{self.name}: expected {self.anno_subdir}/*.txt under {self.root}")
        if not self.frame_dir.is_dir():
            raise DatasetLayoutError(f"{self.name}: expected data_seq/<seq>/ under {self.root}")
        self._names = sorted(p.stem for p in self.anno_dir.glob("*.txt"))

    def _attributes(self, name: str) -> dict[str, bool]:
        for sub in self.att_subdirs:
            path = self.root / sub / f"{name}.txt"
            if path.is_file():
                flags = read_flags(path)
                if len(flags) != len(UAVTRACK112_ATTRIBUTES):
                    raise AnnotationError(f"{path}: expected {len(UAVTRACK112_ATTRIBUTES)} attribute flags, "
                                          f"got {len(flags)}")
                return {n: bool(v) for n, v in zip(UAVTRACK112_ATTRIBUTES, flags, strict=True)}
        return {}

    def get_sequence(self, name: str) -> Sequence:
        gt = self.anno_dir / f"{name}.txt"
        boxes = read_boxes(gt)
        frames = match_frames(self.frame_dir / name, len(boxes), gt)
        return Sequence(name, frames, boxes, valid_boxes(boxes), dataset=self.name,
                        attributes=self._attributes(name))


class UAVTrack112L(UAVTrack112):
    name = "uavtrack112_l"
    anno_subdir = "anno_l"
    att_subdirs = ("att_l", "att")
