"""Parsing of the small text files dataset readers share: box tables, flag lists, frame folders.

Every parse error names the file and the 1-based line, so a user can open the file and fix it.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from .base import AnnotationError, numeric_sort_key

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png", ".bmp")

# Comma, tab, semicolon or blanks, in any mix ("12, 30\t8 9" is four values).
_SEPARATORS = re.compile(r"[,;\s]+")


class FrameCountError(AnnotationError):
    """A frame folder holds fewer (or more) images than its annotation has rows."""

    def __init__(self, message: str, expected: int, found: int) -> None:
        super().__init__(message)
        self.expected = expected
        self.found = found

    def __reduce__(self) -> tuple:  # raised in a worker process, re-raised in its parent
        return type(self), (str(self), self.expected, self.found)


def split_values(line: str) -> list[str]:
    return [t for t in _SEPARATORS.split(line.strip()) if t]


def _to_float(token: str, path: Path, lineno: int) -> float:
    try:
        return float(token)
    except ValueError:
        raise AnnotationError(f"{path}:{lineno}: '{token}' is not a number") from None


def read_table(path: str | Path, ncols: int | None = None) -> np.ndarray:
    """Read a numeric table (one row per non-empty line); 'NaN' stays NaN.

    With ``ncols`` set, every row must have exactly that many values.
    """
    path = Path(path)
    rows: list[list[float]] = []
    width = ncols
    with open(path, encoding="utf-8-sig") as f:
        for lineno, line in enumerate(f, start=1):
            tokens = split_values(line)
            if not tokens:
                continue
            if width is None:
                width = len(tokens)
            if len(tokens) != width:
                raise AnnotationError(
                    f"{path}:{lineno}: expected {width} values, got {len(tokens)}: {line.strip()!r}"
                )
            rows.append([_to_float(t, path, lineno) for t in tokens])
    if not rows:
        return np.zeros((0, width or 0), dtype=np.float64)
    return np.asarray(rows, dtype=np.float64)


def read_boxes(path: str | Path) -> np.ndarray:
    """x, y, w, h rows (comma, tab or space separated) as an (N, 4) float64 array."""
    boxes = read_table(path)
    if boxes.shape[1] != 4 and len(boxes):
        raise AnnotationError(f"{path}:1: expected 4 values x,y,w,h per row, got {boxes.shape[1]}")
    return boxes.reshape(-1, 4)


def read_flags(path: str | Path) -> np.ndarray:
    """Integer flags written one per line or comma-separated on one line, as an int64 array."""
    path = Path(path)
    values: list[int] = []
    with open(path, encoding="utf-8-sig") as f:
        for lineno, line in enumerate(f, start=1):
            for token in split_values(line):
                try:
                    values.append(int(float(token)))
                except ValueError:
                    raise AnnotationError(f"{path}:{lineno}: flag '{token}' is not an integer") from None
    return np.asarray(values, dtype=np.int64)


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


def match_frames(folder: str | Path, count: int, annotation: str | Path) -> list[str]:
    """The numerically sorted images of ``folder``, which must be one per annotation row: a frame more
    or less is an error (dropping or inventing frames would shift every box after the gap)."""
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
