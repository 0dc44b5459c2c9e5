"""Checks of a dataset's on-disk layout and annotations (the ``sbmvtrack data verify`` command).

Reports the on-disk layout found (for datasets read in several layouts, which one), the sequences
and frames found, missing files (table entries without annotation, frame folders, frames), broken
frames (empty, truncated or not an image, found from each file's first and last bytes; ``--quick``
checks only the first and last frame of each video), annotation rows marking an absent target (NaN
or w, h <= 0), annotations whose row count differs from the frame count, and malformed files (with
file and line). Exit status: 0 when clean, 1 when files are missing or annotations are malformed,
2 when the root does not have the dataset's layout at all.
"""

from __future__ import annotations

import os

import numpy as np

from .boxtext import AnnotationError
from .datasets.base import SequenceDataset
from .datasets.textfiles import FrameCountError
from .images import frame_problem

MAX_LISTED = 20


def _frame_problems(ds: SequenceDataset, frames: list[str], quick: bool) -> tuple[list[str], list[str]]:
    """(missing frames, 'path: problem' of broken ones); ``quick`` probes only a video's two ends."""
    probe = frames if not (quick and ds.is_video) else frames[:1] + frames[-1:]
    missing, broken = [], []
    for path in probe:
        why = frame_problem(path) if os.path.isfile(path) else "missing"
        if why == "missing":
            missing.append(path)
        elif why:
            broken.append(f"{path}: {why}")
    return missing, broken


def verify_dataset(ds: SequenceDataset, benchmark: bool, quick: bool = False) -> dict:
    """Walk every sequence of ``ds`` and collect the report (see the module docstring)."""
    report = {"dataset": ds.name, "root": str(ds.root), "layout": ds.layout, "sequences": 0, "frames": 0,
              "visible_frames": 0, "absent_rows": 0, "missing_files": list(ds.missing_entries()), "missing_frames": 0,
              "broken_frames": [], "first_frame_invalid": [], "errors": []}
    for name in ds.sequence_names():
        try:
            seq = ds.get_sequence(name)
        except FrameCountError as err:
            report["missing_frames"] += max(0, err.expected - err.found)
            report["errors"].append({"sequence": name, "error": str(err)})
            continue
        except (AnnotationError, OSError, KeyError, ValueError) as err:
            report["errors"].append({"sequence": name, "error": str(err)})
            continue
        report["sequences"] += 1
        report["frames"] += len(seq)
        report["visible_frames"] += int(seq.visible.sum())
        finite = np.isfinite(seq.boxes).all(axis=1)
        with np.errstate(invalid="ignore"):
            report["absent_rows"] += int((~finite | (seq.boxes[:, 2] <= 0) | (seq.boxes[:, 3] <= 0)).sum())
        missing, broken = _frame_problems(ds, seq.frames, quick)
        report["missing_files"].extend(missing)
        report["broken_frames"].extend(broken)
        if benchmark and len(seq) and not seq.visible[0]:
            report["first_frame_invalid"].append(name)
    report["ok"] = not (report["missing_files"] or report["broken_frames"] or report["errors"]
                        or report["first_frame_invalid"])
    return report


def format_report(r: dict) -> str:
    """The human-readable form of :func:`verify_dataset`'s report."""
    lines = [f"{r['dataset']} at {r['root']}", f"  layout: {r['layout']}",
             f"  sequences: {r['sequences']}   frames: {r['frames']}   visible: {r['visible_frames']}   "
             f"absent-target rows: {r['absent_rows']}"]
    if r["missing_files"]:
        lines.append(f"  missing files: {len(r['missing_files'])}")
        lines += [f"    {path}" for path in r["missing_files"][:MAX_LISTED]]
    if r["missing_frames"]:
        lines.append(f"  missing frames: {r['missing_frames']}")
    if r["broken_frames"]:
        lines.append(f"  broken frames: {len(r['broken_frames'])}")
        lines += [f"    {line}" for line in r["broken_frames"][:MAX_LISTED]]
    if r["first_frame_invalid"]:
        lines.append(f"  sequences without a valid first-frame (init) box: {', '.join(r['first_frame_invalid'])}")
    if r["errors"]:
        lines.append(f"  sequences with errors: {len(r['errors'])}")
        lines += [f"    {e['sequence']}: {e['error']}" for e in r["errors"][:MAX_LISTED]]
    lines.append("  OK" if r["ok"] else "  PROBLEMS FOUND")
    return "\n".join(lines)
