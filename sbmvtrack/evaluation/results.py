"""Result files of a benchmark run: boxes, per-frame times, JSON side files, and their names.

Every writer goes through a temp file in the target folder and ``os.replace``, so a reader (or a
resumed run) never sees a half-written file. Box files hold one ``x,y,w,h`` line per frame; the
reader also accepts the tab-, space- and semicolon-separated files other toolkits write (and ``", "``):
the one box-file format of :mod:`sbmvtrack.data.boxtext`, with this module's errors (a
blank line inside a result file is an error here, not skipped: it would shift every later frame).

A results folder of ``sbmvtrack test`` holds ``run_info.json`` and, per sequence, ``<seq>.txt``,
``<seq>_time.txt`` and ``<seq>_rates.json`` (see :mod:`sbmvtrack.evaluation.runner`).

File names: ``plain`` names a sequence's box file ``<seq>.txt`` (pysot-toolkit, the vision4robotics
UAV toolkits). ``pytracking`` uses the sequence names of pytracking's and OSTrack's dataset readers,
which put a prefix before some benchmarks' names (``PYTRACKING_PREFIXES``): UAV123 is ``uav_<seq>``
(pytracking and OSTrack ``uavdataset.py``), and so is UAV123@10fps in the OSTrack-family readers
that add it (``uav123_10fpsdataset.py``). UAV20L, UAVDT, VisDrone, UAVTrack112, LaSOT and GOT-10k
have no prefix there, so both styles give the same names for them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from sbmvtrack.data.boxtext import format_boxes, numbered_lines
from sbmvtrack.foundation.errors import SbmvtrackError
from sbmvtrack.foundation.fileio import write_text_atomic

RUN_INFO = "run_info.json"
RATES_SUFFIX = "_rates.json"


class ResultFileError(SbmvtrackError, ValueError):
    """A result file is missing or malformed; the message names the file (and the line)."""


RESULT_NAME_STYLES = ("plain", "pytracking")
PYTRACKING_PREFIXES = {"uav123": "uav_", "uav123_10fps": "uav_"}


def result_stem(dataset: str, sequence: str, style: str = "plain") -> str:
    """The file stem of a sequence's results: ``bike1`` (plain) or ``uav_bike1`` (pytracking, UAV123)."""
    if style not in RESULT_NAME_STYLES:
        raise ValueError(f"unknown result-name style '{style}' (known: {', '.join(RESULT_NAME_STYLES)})")
    prefix = PYTRACKING_PREFIXES.get(dataset.lower(), "") if style == "pytracking" else ""
    return prefix + sequence


def find_box_file(results_dir: str | os.PathLike, dataset: str, sequence: str) -> Path:
    """The box file of ``sequence`` under either name style; both present, or neither, is an error."""
    results_dir = Path(results_dir)
    names = dict.fromkeys(f"{result_stem(dataset, sequence, s)}.txt" for s in RESULT_NAME_STYLES)
    present = [results_dir / n for n in names if (results_dir / n).is_file()]
    if len(present) > 1:
        raise ResultFileError(f"{results_dir}: both {' and '.join(p.name for p in present)} exist for sequence "
                              f"'{sequence}'; keep the one that holds this tracker's results")
    if not present:
        raise ResultFileError(f"{results_dir}: missing result file {' or '.join(names)} for sequence '{sequence}'")
    return present[0]


def sequence_files(out_dir: str | os.PathLike, name: str) -> tuple[Path, Path, Path]:
    """(boxes, times, rates) paths of a sequence."""
    out = Path(out_dir)
    return out / f"{name}.txt", out / f"{name}_time.txt", out / f"{name}{RATES_SUFFIX}"


def is_finished(out_dir: str | os.PathLike, name: str) -> bool:
    return all(p.is_file() for p in sequence_files(out_dir, name))


def folder_labels(dirs: list[Path]) -> list[str]:
    """A run's (a tracker's) name per results folder: the folder's name; folders sharing a name are told
    apart by their parent's name."""
    names = [d.name for d in dirs]
    return [f"{d.parent.name}/{d.name}" if names.count(d.name) > 1 else d.name for d in dirs]


def write_boxes(path: str | os.PathLike, boxes: np.ndarray, int_boxes: bool = False) -> None:
    write_text_atomic(path, format_boxes(boxes, int_boxes))


def _data_lines(path: Path) -> list[tuple[int, str, list[str]]]:
    """(line number, stripped text, values); trailing blank lines are dropped, inner ones are kept (errors)."""
    try:
        lines = list(numbered_lines(path))
    except FileNotFoundError as err:
        raise ResultFileError(f"result file not found: {path}") from err
    except UnicodeDecodeError as err:
        raise ResultFileError(f"{path}: not a text file ({err})") from err
    while lines and not lines[-1][1]:
        lines.pop()
    return lines


def read_boxes(path: str | os.PathLike, expected_len: int | None = None) -> np.ndarray:
    """Read an (N, 4) float64 box file separated by commas, tabs or spaces; NaN / nan allowed."""
    path = Path(path)
    rows = []
    for lineno, line, fields in _data_lines(path):
        if len(fields) != 4:
            raise ResultFileError(f"{path}:{lineno}: expected 4 values x,y,w,h, got {len(fields)}: {line!r}")
        try:
            rows.append([float(f) for f in fields])
        except ValueError as err:
            raise ResultFileError(f"{path}:{lineno}: not a number in {line!r}") from err
    if expected_len is not None and len(rows) != expected_len:
        raise ResultFileError(f"{path}: {len(rows)} boxes, but the sequence has {expected_len} frames")
    if not rows:
        raise ResultFileError(f"{path}: no boxes")
    return np.asarray(rows, dtype=np.float64)


def write_times(path: str | os.PathLike, seconds: list[float] | np.ndarray) -> None:
    """One per-frame wall-clock time in seconds per line."""
    write_text_atomic(path, "".join(f"{float(t):.6f}\n" for t in seconds))


def read_times(path: str | os.PathLike) -> np.ndarray:
    path = Path(path)
    values = []
    for lineno, line, _ in _data_lines(path):
        try:
            values.append(float(line))
        except ValueError as err:
            raise ResultFileError(f"{path}:{lineno}: expected one time in seconds, got {line!r}") from err
    return np.asarray(values, dtype=np.float64)


def write_json(path: str | os.PathLike, obj: Any) -> None:
    write_text_atomic(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise ResultFileError(f"result file not found: {path}") from err
    except json.JSONDecodeError as err:
        raise ResultFileError(f"{path}:{err.lineno}: invalid JSON: {err.msg}") from err
