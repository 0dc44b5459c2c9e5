"""UAVDT (single-object part): 50 sequences of ``img%06d.jpg`` frames with ground truth
``anno/<seq>_gt.txt`` (comma-separated integers; it ships with the SOT toolkit, whose
``UAV-benchmark-SOT_v1.0/anno/`` folder is accepted as is). Attributes: ``anno/att/<seq>_att.txt``.

Three frame layouts are detected, in this order:

- ``official``: ``UAV-benchmark-S/<seq>/``, as the dataset unpacks;
- ``sequences``: ``sequences/<seq>/``, the re-arrangement the OSTrack-family UAV trackers read
  (e.g. ORTrack's ``uavdtdataset.py``);
- ``toolkit``: ``data_seq/<seq>/``, the layout of the vision4robotics UAV-tracking toolkits
  (e.g. PRL-Track's ``toolkit/datasets/uavdt.py``).
"""

from __future__ import annotations

from pathlib import Path

from sbmvtrack.data.boxtext import read_boxes

from .base import DatasetLayoutError, Sequence, SequenceDataset
from .textfiles import match_frames, valid_boxes
from .uav123 import read_attribute_file

# The 9 flags of the SOT toolkit's *_att.txt files, in file order.
UAVDT_ATTRIBUTES = ["BC", "CM", "OM", "SO", "IV", "OB", "SV", "LT", "LO"]

# layout name -> frame folder under the root (checked in this order).
FRAME_LAYOUTS = {"official": "UAV-benchmark-S", "sequences": "sequences", "toolkit": "data_seq"}


class UAVDT(SequenceDataset):
    name = "uavdt"

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self.anno_dir = next(
            (self.root / d for d in ("anno", "UAV-benchmark-SOT_v1.0/anno") if any((self.root / d).glob("*_gt.txt"))),
            None,
        )
        if self.anno_dir is None:
            raise DatasetLayoutError(f"uavdt: expected anno/<seq>_gt.txt (from the SOT toolkit) under {self.root}")
        found = next(((k, d) for k, d in FRAME_LAYOUTS.items() if (self.root / d).is_dir()), None)
        if found is None:
            raise DatasetLayoutError(
                f"uavdt: expected the frame folders UAV-benchmark-S/<seq>/, sequences/<seq>/ or data_seq/<seq>/ "
                f"under {self.root}"
            )
        kind, folder = found
        self.frame_dir = self.root / folder
        self.layout = f"{kind} ({folder}/<seq>/ + {self.anno_dir.relative_to(self.root)}/<seq>_gt.txt)"
        self._names = sorted(p.name[: -len("_gt.txt")] for p in self.anno_dir.glob("*_gt.txt"))

    def get_sequence(self, name: str) -> Sequence:
        gt = self.anno_dir / f"{name}_gt.txt"
        boxes = read_boxes(gt)
        frames = match_frames(self.frame_dir / name, len(boxes), gt)
        att = self.anno_dir / "att" / f"{name}_att.txt"
        attributes = read_attribute_file(att, UAVDT_ATTRIBUTES) if att.is_file() else {}
        return Sequence(name, frames, boxes, valid_boxes(boxes), dataset=self.name, attributes=attributes)
