"""The readers' side of the small files of datasets: frame folders matched to annotation rows, and
which rows are real boxes. The text format of the annotations themselves is :mod:`sbmvtrack.data.boxtext`.

Speed: frame folders whose files follow a numbering pattern (``%08d.jpg`` from 1, ...) are built by
formatting names, with two ``stat`` calls instead of listing and sorting the folder.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from sbmvtrack.data.boxtext import AnnotationError

from .base import numeric_sort_key

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp")


class FrameCountError(AnnotationError):
    """A frame folder holds fewer (or more) images than its annotation has rows."""

    def __init__(self, message: str, expected: int, found: int) -> None:
        super().__init__(message)
        self.expected = expected
        self.found = found

    def __reduce__(self) -> tuple:  # raised in a worker process, re-raised in its parent
        return type(self), (str(self), self.expected, self.found)


def list_images(folder: str | Path) -> list[str]:
    """Image files of a frame folder, sorted numerically ('img2' before 'img10')."""
    folder = Path(folder)
    try:
        names = [n for n in os.listdir(folder) if n.lower().endswith(IMAGE_EXTENSIONS)]
    except FileNotFoundError:
        return []
    names.sort(key=numeric_sort_key)
    return [str(folder / n) for n in names]


def frame_number(path: str | Path) -> int | None:
    """The last integer in a frame's file name ('img000123.jpg' -> 123)."""
    digits = re.findall(r"\d+", Path(path).stem)
    return int(digits[-1]) if digits else None


def numbered_frames(folder: str | Path, count: int, pattern: str, start: int = 1) -> list[str] | None:
    """``folder / pattern.format(i)`` for i = start .. start + count - 1, without listing the folder.

    Returns None (the caller lists the folder instead) unless the first and the last of those files
    exist, no file numbered ``start - 1`` precedes them (listing would start there) and none numbered
    ``start + count`` follows them (a folder with more frames than rows must fail as such). A file
    missing in between is then a failed image read (counted and skipped by the loader), not a silent
    shift of every later frame against its annotation row.
    """
    folder = Path(folder)
    if count <= 0:
        return None
    first, last = folder / pattern.format(start), folder / pattern.format(start + count - 1)
    if not (first.is_file() and last.is_file()):
        return None
    if start > 0 and (folder / pattern.format(start - 1)).exists():
        return None
    if (folder / pattern.format(start + count)).exists():
        return None
    return [str(folder / pattern.format(i)) for i in range(start, start + count)]


def match_frames(folder: str | Path, count: int, annotation: str | Path, pattern: str | None = None,
                 start: int = 1) -> list[str]:
    """The numerically sorted images of ``folder``, which must be one per annotation row: a frame more
    or less is an error (dropping or inventing frames would shift every box after the gap).

    With ``pattern`` (e.g. ``"{:08d}.jpg"``, numbered from ``start``) the paths are formatted when the
    folder follows it (see :func:`numbered_frames`), and listed otherwise.
    """
    if pattern is not None:
        named = numbered_frames(folder, count, pattern, start)
        if named is not None:
            return named
    frames = list_images(folder)
    if len(frames) != count:
        raise FrameCountError(
            f"{folder}: {len(frames)} images, but {annotation} has {count} rows", count, len(frames)
        )
    return frames


def valid_boxes(boxes: np.ndarray) -> np.ndarray:
    """Rows that are a real box: finite and with positive width and height."""
    finite = np.isfinite(boxes).all(axis=1)
    with np.errstate(invalid="ignore"):
        return finite & (boxes[:, 2] > 0) & (boxes[:, 3] > 0)
