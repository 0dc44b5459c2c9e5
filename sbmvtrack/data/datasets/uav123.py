"""UAV123, UAV123@10fps, UAV20L and the synthetic benchmark (all in the UAV123 layout).

- UAV123: frames ``data_seq/UAV123/<folder>/%06d.jpg`` (91 folders), annotations
  ``anno/UAV123/<seq>.txt`` (123 sub-sequences, ``NaN,NaN,NaN,NaN`` where the target is absent) and
  optional attributes ``anno/UAV123/att/<seq>.txt`` (one line of 12 comma-separated 0/1 flags).
  The sub-sequence frame ranges are the official table (uav123_tables.py).
- UAV123@10fps: the same under ``UAV123_10fps`` (``UAV123@10fps`` also accepted), own table
  (layout ``official``). Also the layout of SiamAPN's and the other vision4robotics toolkits
  (``toolkit/datasets/uav10fps.py``), layout ``toolkit``: one folder ``data_seq/<seq>/`` per
  sub-sequence, already cut to its range, with ``anno/<seq>.txt`` (attributes, when present, in
  ``anno/att/<seq>.txt``). Its frames are the first numerically sorted images of the folder, and the
  row count is still checked against the official table. The official layout wins when both exist.
- UAV20L: ``anno/UAV20L/<seq>.txt``, frames from ``data_seq/UAV123/``.
- synthetic: ``data_seq/UAV123/<seq>/`` and ``anno/UAV123/<seq>.txt``; every annotation file is a
  sequence over its whole folder (no table).
"""

from __future__ import annotations

from pathlib import Path

from sbmvtrack.data.boxtext import AnnotationError, read_boxes, read_flags

from .base import DatasetLayoutError, Sequence, SequenceDataset
from .textfiles import FrameCountError, frame_number, list_images, match_frames, valid_boxes
from .uav123_tables import UAV20L_TABLE, UAV123_10FPS_TABLE, UAV123_ATTRIBUTES, UAV123_TABLE


def read_attribute_file(path: Path, names: list[str]) -> dict[str, bool]:
    flags = read_flags(path)
    if len(flags) != len(names):
        raise AnnotationError(f"{path}: expected {len(names)} attribute flags ({', '.join(names)}), got {len(flags)}")
    return {n: bool(v) for n, v in zip(names, flags, strict=True)}


class UAV123Layout(SequenceDataset):
    """Shared reader; subclasses pick the folders and the frame-range table."""

    name = "uav123"
    data_subdirs: tuple[str, ...] = ("UAV123",)
    anno_subdirs: tuple[str, ...] = ("UAV123",)
    table: dict[str, tuple[str, int, int]] | None = UAV123_TABLE
    # Whether the toolkit layout (data_seq/<seq>/ + anno/<seq>.txt, one folder per sub-sequence) is read.
    accepts_toolkit_layout = False

    def __init__(self, root: str | Path) -> None:
        super().__init__(root)
        self.anno_dir = self._pick("anno", self.anno_subdirs)
        self.data_dir = self._pick("data_seq", self.data_subdirs)
        self.toolkit_layout = False
        if self.anno_dir is not None and any(self.anno_dir.glob("*.txt")) and self.data_dir is not None:
            self.layout = (f"official (data_seq/{self.data_dir.name}/<folder>/ + "
                           f"anno/{self.anno_dir.name}/<seq>.txt)")
        elif self.accepts_toolkit_layout and self._toolkit_layout_found():
            self.anno_dir, self.data_dir = self.root / "anno", self.root / "data_seq"
            self.toolkit_layout = True
            self.layout = "toolkit (data_seq/<seq>/ + anno/<seq>.txt)"
        else:
            self._raise_layout_error()

    def _toolkit_layout_found(self) -> bool:
        """data_seq/ plus at least one anno/<seq>.txt named after an entry of the table."""
        anno = self.root / "anno"
        return (self.root / "data_seq").is_dir() and any((anno / f"{n}.txt").is_file() for n in self.table or {})

    def _raise_layout_error(self) -> None:
        if self.anno_dir is None or not any(self.anno_dir.glob("*.txt")):
            message = f"{self.name}: expected anno/{self.anno_subdirs[0]}/*.txt under {self.root}"
        else:
            message = f"{self.name}: expected data_seq/{self.data_subdirs[0]}/<folder>/ under {self.root}"
        if self.accepts_toolkit_layout:
            message += " (or the toolkit layout: data_seq/<seq>/ + anno/<seq>.txt)"
        raise DatasetLayoutError(message)

    def _pick(self, top: str, subdirs: tuple[str, ...]) -> Path | None:
        for sub in subdirs:
            if (self.root / top / sub).is_dir():
                return self.root / top / sub
        return None

    def _entries(self) -> dict[str, tuple[str, int, int] | None]:
        if self.table is not None:
            return dict(self.table)
        return {p.stem: None for p in sorted(self.anno_dir.glob("*.txt"))}

    def sequence_names(self) -> list[str]:
        return [n for n in self._entries() if (self.anno_dir / f"{n}.txt").is_file()]

    def missing_entries(self) -> list[str]:
        missing = []
        for name, entry in self._entries().items():
            if not (self.anno_dir / f"{name}.txt").is_file():
                missing.append(str(self.anno_dir / f"{name}.txt"))
            folder = entry[0] if entry and not self.toolkit_layout else name
            if not (self.data_dir / folder).is_dir():
                missing.append(str(self.data_dir / folder) + "/")
        return sorted(set(missing))

    def get_sequence(self, name: str) -> Sequence:
        entries = self._entries()
        if name not in entries:
            raise KeyError(f"{self.name}: unknown sequence '{name}'")
        gt = self.anno_dir / f"{name}.txt"
        boxes = read_boxes(gt)
        folder, start, end = entries[name] or (name, 1, len(boxes))
        if len(boxes) != end - start + 1:
            raise AnnotationError(
                f"{gt}: {len(boxes)} rows, but the official range of {name} is frames {start}-{end} "
                f"({end - start + 1} frames)"
            )
        if self.toolkit_layout:  # the folder holds this sub-sequence only
            frames = match_frames(self.data_dir / name, len(boxes), gt)
        else:
            frames = self._frames(self.data_dir / folder, start, end, gt)
        if entries[name] is None and not self.toolkit_layout:  # no table: the folder is this one sequence
            found = len(list_images(self.data_dir / folder))
            if found != len(boxes):
                raise FrameCountError(f"{self.data_dir / folder}: {found} images, but {gt} has {len(boxes)} rows",
                                      len(boxes), found)
        attributes = {}
        att = self.anno_dir / "att" / f"{name}.txt"
        if att.is_file():
            attributes = read_attribute_file(att, UAV123_ATTRIBUTES)
        return Sequence(name, frames, boxes, valid_boxes(boxes), dataset=self.name, attributes=attributes)

    @staticmethod
    def _frames(folder: Path, start: int, end: int, gt: Path) -> list[str]:
        by_number = {frame_number(p): p for p in list_images(folder)}
        frames = [by_number.get(k) for k in range(start, end + 1)]
        absent = [start + i for i, p in enumerate(frames) if p is None]
        if absent:
            raise FrameCountError(
                f"{folder}: {len(absent)} of frames {start}-{end} (needed by {gt}) are missing, first {absent[0]}",
                end - start + 1, end - start + 1 - len(absent),
            )
        return frames


class UAV123(UAV123Layout):
    name = "uav123"


class UAV123_10fps(UAV123Layout):  # noqa: N801 - the benchmark's own name
    name = "uav123_10fps"
    data_subdirs = ("UAV123_10fps", "UAV123@10fps")
    anno_subdirs = ("UAV123_10fps", "UAV123@10fps")
    table = UAV123_10FPS_TABLE
    accepts_toolkit_layout = True


class UAV20L(UAV123Layout):
    name = "uav20l"
    anno_subdirs = ("UAV20L",)
    table = UAV20L_TABLE


class SyntheticUAV(UAV123Layout):
    name = "synthetic"
    table = None
