"""LaSOT: ``<root>/<class>/<class>-<k>/img/%08d.jpg`` with ``groundtruth.txt`` (comma-separated x,y,w,h),
``full_occlusion.txt`` and ``out_of_view.txt`` (one line of comma-separated 0/1 flags each).

A frame is visible when it is neither fully occluded nor out of view and w > 0, h > 0. Splits come
from a names file (one ``<class>-<k>`` per line): ``split='train'`` / ``'test'`` read
``training_set.txt`` / ``testing_set.txt`` under the root when present, else the official protocol
(the 280 test sequences below; training is every other sequence found, 1120 in the full set);
``'all'`` reads both (to check a download); any other split value is taken as the path of a names
file. A missing split is an error, as in OSTrack's LaSOT reader: training on the test set by
accident is the mistake it prevents.
"""

from __future__ import annotations

import os
from pathlib import Path

from sbmvtrack.data.boxtext import AnnotationError, read_boxes, read_flags, split_values

from .base import DatasetChoiceError, DatasetLayoutError, Sequence, SequenceDataset
from .textfiles import match_frames, valid_boxes

SPLIT_FILES = {"train": "training_set.txt", "test": "testing_set.txt"}

# The official test set: 4 sequences of each of the 70 classes (public protocol, re-typed).
_TEST_INDICES = """
airplane 1 9 13 15; basketball 1 6 7 11; bear 2 4 6 17; bicycle 2 7 9 18; bird 2 3 15 17; boat 3 4 12 17;
book 3 10 11 19; bottle 1 12 14 18; bus 2 5 17 19; car 2 6 9 17; cat 1 3 18 20; cattle 2 7 12 13;
spider 14 16 18 20; coin 3 6 7 18; crab 3 6 12 18; surfboard 4 5 8 12; cup 1 4 7 17; deer 4 8 10 14;
dog 1 7 15 19; guitar 3 8 10 16; person 1 5 10 12; pig 2 10 13 18; rubicCube 1 6 14 19; swing 10 14 17 20;
drone 2 7 13 15; pool 3 7 12 15; rabbit 10 13 17 19; racing 10 15 16 20; robot 1 5 8 19; sepia 6 8 13 16;
sheep 3 5 7 9; skateboard 3 8 16 19; tank 6 9 14 16; tiger 4 6 12 18; train 1 7 11 20; truck 3 6 7 16;
turtle 5 8 9 16; umbrella 2 9 17 19; yoyo 7 15 17 19; zebra 10 14 16 17; elephant 1 12 16 18;
goldfish 3 7 8 10; hat 1 2 5 18; kite 4 6 10 15; motorcycle 1 3 9 18; mouse 1 8 9 17; flag 2 3 5 9;
frog 3 4 9 20; gametarget 1 2 7 13; hand 2 3 9 16; helmet 5 11 13 19; licenseplate 6 12 13 15;
electricfan 1 10 18 20; chameleon 3 6 11 20; crocodile 3 4 10 14; gecko 1 5 16 19; fox 2 3 5 20;
giraffe 2 10 13 15; gorilla 4 6 9 13; hippo 1 7 9 20; horse 1 4 12 15; kangaroo 2 5 11 14;
leopard 1 7 16 20; lion 1 5 12 20; lizard 1 3 6 13; microphone 2 6 14 16; monkey 3 4 9 17;
shark 2 3 5 6; squirrel 8 11 13 19; volleyball 1 13 18 19
"""
LASOT_TEST = frozenset(
    f"{cls}-{k}" for entry in _TEST_INDICES.split(";") for cls, *ks in [entry.split()] for k in ks
)


def read_names_file(path: Path) -> list[str]:
    names: list[str] = []
    with open(path, encoding="utf-8-sig") as f:
        for line in f:
            names.extend(split_values(line))
    return names


class LaSOT(SequenceDataset):
    name = "lasot"

    def __init__(self, root: str | Path, split: str | None = None) -> None:
        super().__init__(root)
        found = self._scan()
        if not found:
            raise DatasetLayoutError(
                f"lasot: expected <class>/<class>-<k>/groundtruth.txt under {self.root}"
            )
        self._names = self._apply_split(found, split)

    def _scan(self) -> list[str]:
        names = []
        for cls in sorted(e.name for e in os.scandir(self.root) if e.is_dir()):
            for entry in sorted(os.scandir(self.root / cls), key=lambda e: e.name):
                if entry.is_dir() and (Path(entry.path) / "groundtruth.txt").is_file():
                    names.append(entry.name)
        return names

    def _apply_split(self, found: list[str], split: str | None) -> list[str]:
        if split in (None, ""):
            raise DatasetChoiceError(
                "lasot: choose a split: 'train' (the 1120 training sequences) or 'test' (the 280 test "
                "sequences); 'all' reads both, a path reads a names file"
            )
        if split == "all":
            return found
        path = self.root / SPLIT_FILES[split] if split in SPLIT_FILES else Path(split)
        if split in SPLIT_FILES and not path.is_file():  # the official protocol
            return [n for n in found if (n in LASOT_TEST) == (split == "test")]
        if not path.is_file():
            raise DatasetLayoutError(
                f"lasot: split '{split}' is neither train/test nor a names file (one <class>-<k> per line): {path}"
            )
        wanted = read_names_file(path)
        have = set(found)
        missing = [n for n in wanted if n not in have]
        if missing:
            raise DatasetLayoutError(
                f"lasot: {len(missing)} sequences of {path} are not under {self.root}, e.g. {missing[:3]}"
            )
        return wanted

    def get_sequence(self, name: str) -> Sequence:
        folder = self.root / name.rsplit("-", 1)[0] / name
        gt = folder / "groundtruth.txt"
        boxes = read_boxes(gt)
        flags = {}
        for fname in ("full_occlusion.txt", "out_of_view.txt"):
            path = folder / fname
            if not path.is_file():
                raise AnnotationError(f"lasot: missing {path}")
            flags[fname] = read_flags(path)
            if len(flags[fname]) != len(boxes):
                raise AnnotationError(f"{path}: {len(flags[fname])} flags, but {gt} has {len(boxes)} rows")
        visible = (flags["full_occlusion.txt"] == 0) & (flags["out_of_view.txt"] == 0) & valid_boxes(boxes)
        frames = match_frames(folder / "img", len(boxes), gt, pattern="{:08d}.jpg")
        return Sequence(name, frames, boxes, visible, dataset=self.name)
