"""`sbmvtrack data verify NAME --root PATH [--split S] [--json]`: check a dataset's layout and annotations.

Reports the on-disk layout found (for datasets read in several layouts, which one), the sequences
and frames found, missing files (table entries without annotation, frame folders, frames), broken
frames (empty, truncated or not an image, found from each file's first and last bytes; ``--quick``
checks only the first and last frame of each video), annotation rows marking an absent target (NaN
or w, h <= 0), annotations whose row count differs from the frame count, and malformed files (with
file and line). Exit status: 0 when clean, 1 when files are missing or annotations are malformed,
2 when the root does not have the dataset's layout at all.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

from .datasets import BENCHMARK_NAMES, DatasetLayoutError, SequenceDataset, build_dataset
from .datasets.base import AnnotationError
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


def _print_report(r: dict) -> None:
    print(f"{r['dataset']} at {r['root']}")
    print(f"  layout: {r['layout']}")
    print(f"  sequences: {r['sequences']}   frames: {r['frames']}   visible: {r['visible_frames']}   "
          f"absent-target rows: {r['absent_rows']}")
    if r["missing_files"]:
        print(f"  missing files: {len(r['missing_files'])}")
        for path in r["missing_files"][:MAX_LISTED]:
            print(f"    {path}")
    if r["missing_frames"]:
        print(f"  missing frames: {r['missing_frames']}")
    if r["broken_frames"]:
        print(f"  broken frames: {len(r['broken_frames'])}")
        for line in r["broken_frames"][:MAX_LISTED]:
            print(f"    {line}")
    if r["first_frame_invalid"]:
        print(f"  sequences without a valid first-frame (init) box: {', '.join(r['first_frame_invalid'])}")
    if r["errors"]:
        print(f"  sequences with errors: {len(r['errors'])}")
        for e in r["errors"][:MAX_LISTED]:
            print(f"    {e['sequence']}: {e['error']}")
    print("  OK" if r["ok"] else "  PROBLEMS FOUND")


def cmd_verify(args: argparse.Namespace) -> int:
    try:
        ds = build_dataset(args.name, args.root, split=getattr(args, "split", None))
    except (DatasetLayoutError, AnnotationError, ValueError) as err:
        if getattr(args, "json", False):
            print(json.dumps({"dataset": args.name, "root": args.root, "ok": False, "layout_error": str(err)}))
        else:
            print(f"error: {err}", file=sys.stderr)
        return 2
    report = verify_dataset(ds, args.name.lower() in BENCHMARK_NAMES, getattr(args, "quick", False))
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        _print_report(report)
    return 0 if report["ok"] else 1
