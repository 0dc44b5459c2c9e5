"""The small text files of datasets and results: box tables, flag lists, frame folders.

One box-file format for annotations and tracker results: values separated by commas, tabs,
semicolons or blanks in any mix, UTF-8 with or without a byte-order mark, LF or CRLF line ends
(:func:`numbered_lines`); boxes are written as one ``x,y,w,h`` line each (:func:`format_boxes`).
Every parse error names the file and the 1-based line, so a user can open the file and fix it.

Speed: a well-formed file is parsed by numpy's C reader (``np.loadtxt``) in one call; only a file it
rejects goes through the line-by-line reader, which finds and names the bad line. Frame folders whose
files follow a numbering pattern (``%08d.jpg`` from 1, ...) are built by formatting names, with two
``stat`` calls instead of listing and sorting the folder.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Iterator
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


def numbered_lines(path: str | Path) -> Iterator[tuple[int, str, list[str]]]:
    """(1-based line number, the stripped line, its values) of every line of a text file (BOM and CRLF
    removed); blank lines are yielded too (no values), for a reader to skip or refuse."""
    with open(path, encoding="utf-8-sig") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.strip()
            yield lineno, text, split_values(text)


def format_boxes(boxes: np.ndarray, int_boxes: bool = False) -> str:
    """One ``x,y,w,h`` line per row: floats with 4 decimals, or truncated toward zero (OSTrack family)."""
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes must be an (N, 4) array, got shape {boxes.shape}")
    if int_boxes:
        if not np.isfinite(boxes).all():
            raise ValueError("int-truncated boxes cannot hold NaN or inf")
        rows = (",".join(str(int(v)) for v in row) for row in np.trunc(boxes))
    else:
        rows = (",".join(f"{v:.4f}" for v in row) for row in boxes)
    return "".join(f"{r}\n" for r in rows)


def _to_float(token: str, path: Path, lineno: int) -> float:
    try:
        return float(token)
    except ValueError:
        raise AnnotationError(f"{path}:{lineno}: '{token}' is not a number") from None


# The separators of split_values, mapped to blanks so that np.loadtxt's whitespace splitting applies.
_TO_BLANKS = str.maketrans({",": " ", ";": " "})


def _fast_table(path: Path) -> np.ndarray | None:
    """The whole table through numpy's C parser; None when it is not a clean rectangle of numbers."""
    with open(path, encoding="utf-8-sig") as f:
        text = f.read().translate(_TO_BLANKS)
    if not text.strip():
        return None
    try:
        table = np.loadtxt(io.StringIO(text), dtype=np.float64, comments=None, ndmin=2)
    except ValueError:  # a bad token or ragged rows: the slow reader names the line
        return None
    return table


def read_table(path: str | Path, ncols: int | None = None) -> np.ndarray:
    """Read a numeric table (one row per non-empty line); 'NaN' stays NaN.

    With ``ncols`` set, every row must have exactly that many values.
    """
    path = Path(path)
    fast = _fast_table(path)
    if fast is not None and (ncols is None or fast.shape[1] == ncols):
        return fast
    return _slow_table(path, ncols)


def _slow_table(path: Path, ncols: int | None) -> np.ndarray:
    rows: list[list[float]] = []
    width = ncols
    for lineno, line, tokens in numbered_lines(path):
        if not tokens:
            continue
        if width is None:
            width = len(tokens)
        if len(tokens) != width:
            raise AnnotationError(f"{path}:{lineno}: expected {width} values, got {len(tokens)}: {line!r}")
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
    fast = _fast_table(path)
    if fast is not None and np.isfinite(fast).all():
        return np.trunc(fast).astype(np.int64).reshape(-1)  # int(float(token)), as the slow reader
    values: list[int] = []
    for lineno, _, tokens in numbered_lines(path):
        for token in tokens:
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
