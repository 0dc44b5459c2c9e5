"""The box text format: the one file format of box annotations, flag lists and tracker results.

Values are separated by commas, tabs, semicolons or blanks in any mix, in UTF-8 with or without a
byte-order mark, with LF or CRLF line ends (:func:`numbered_lines`); boxes are written as one
``x,y,w,h`` line each (:func:`format_boxes`). Every parse error names the file and the 1-based line,
so a user can open the file and fix it. Readers (``data.datasets``) and writers (results, the
synthetic benchmark) both use this module; it imports nothing of theirs.

Speed: a well-formed file is parsed by numpy's C reader (``np.loadtxt``) in one call; only a file it
rejects goes through the line-by-line reader, which finds and names the bad line.
"""

from __future__ import annotations

import io
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sbmvtrack.foundation.errors import SbmvtrackError

# Comma, tab, semicolon or blanks, in any mix ("12, 30\t8 9" is four values).
_SEPARATORS = re.compile(r"[,;\s]+")
# How the datasets' annotation files mark a frame without the target (UAV123, GOT-10k).
ABSENT_ROW = "NaN,NaN,NaN,NaN"


class AnnotationError(SbmvtrackError, ValueError):
    """An annotation file is malformed; the message names the file and the line."""


def split_values(line: str) -> list[str]:
    return [t for t in _SEPARATORS.split(line.strip()) if t]


def numbered_lines(path: str | Path) -> Iterator[tuple[int, str, list[str]]]:
    """(1-based line number, the stripped line, its values) of every line of a text file (BOM and CRLF
    removed); blank lines are yielded too (no values), for a reader to skip or refuse."""
    with open(path, encoding="utf-8-sig") as f:
        for lineno, line in enumerate(f, start=1):
            text = line.strip()
            yield lineno, text, split_values(text)


def format_boxes(boxes: np.ndarray, int_boxes: bool = False, absent_rows: bool = False) -> str:
    """One ``x,y,w,h`` line per row: floats with 4 decimals, or truncated toward zero (OSTrack family).

    With ``absent_rows`` (annotation files) a row that is not all finite is written as
    :data:`ABSENT_ROW`; without it such a row is an error in int boxes, and kept as it is in float ones.
    """
    boxes = np.asarray(boxes, dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        raise ValueError(f"boxes must be an (N, 4) array, got shape {boxes.shape}")
    finite = np.isfinite(boxes).all(axis=1)
    if int_boxes and not absent_rows and not finite.all():
        raise ValueError("int-truncated boxes cannot hold NaN or inf")
    rows = (_format_row(row, int_boxes) if ok or not absent_rows else ABSENT_ROW
            for row, ok in zip(boxes, finite, strict=True))
    return "".join(f"{r}\n" for r in rows)


def _format_row(row: np.ndarray, int_boxes: bool) -> str:
    if int_boxes:
        return ",".join(str(int(v)) for v in np.trunc(row))
    return ",".join(f"{v:.4f}" for v in row)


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
