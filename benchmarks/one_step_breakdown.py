"""Where a checkpoint's one-step figure loses to staying put. Tracks every ``--stride``-th frame pair of the
demo's photo training sequences and of a validation set's photo split (as ``release_curve.py --fit``) and
splits the IoU gain over staying put (mean +- s.e. clustered by sequence) into:

- *jumps*: pairs where the box that stays put still holds the target's centre and the tracker's does not
  (the peak went to something else), and their share of the gain;
- *boxes*: on pairs where both hold the centre, the tracker's IoU against staying put's, and the size error
  (mean log of predicted over true area);
- the tracker's confidence (the windowed peak) on jumps and on the other pairs (quartiles), and the gain
  by confidence terciles: whether a low peak marks a jump;
- the gain by how far the target moved (terciles of staying put's IoU), by its size (terciles of
  sqrt(area)), and by each sequence attribute that some sequences have and others lack (validation only).

Prints one JSON object.

    python benchmarks/one_step_breakdown.py --checkpoint sbmvtrack/weights/sbmvtrack_release.pt --val-set fresh
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from sbmvtrack.apps.demo import make_data
from sbmvtrack.apps.experiments import (
    FULL,
    ONE_STEP_STRIDE,
    VALIDATION_SETS,
    one_step_pairs_cached,
    validation_set_roots,
)
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.evaluation.diagnostics import OneStepPairs, clustered_se
from sbmvtrack.foundation.runtime import set_threads
from sbmvtrack.foundation.timing import host_stamp
from sbmvtrack.models.pretrained import file_sha256


def _gain(gains: np.ndarray, owner: np.ndarray, mask: np.ndarray) -> dict:
    se = clustered_se(gains[mask], owner[mask])  # nan under two sequences, none at all included
    return {"pairs": int(mask.sum()), "gain": round(float(gains[mask].mean()), 4) if mask.any() else None,
            "se": None if np.isnan(se) else round(se, 4)}


def _quartiles(values: np.ndarray) -> list[float] | None:
    return [round(float(q), 4) for q in np.quantile(values, [0.25, 0.5, 0.75])] if len(values) else None


def _terciles(values: np.ndarray, gains: np.ndarray, owner: np.ndarray) -> list[dict]:
    """Thirds of the pairs by rank of ``values`` (ties split by position, so no third is empty)."""
    rows = []
    for part in np.array_split(np.argsort(values, kind="stable"), 3):
        mask = np.zeros(len(values), dtype=bool)
        mask[part] = True
        rows.append({"from": round(float(values[mask].min()), 3), "to": round(float(values[mask].max()), 3),
                     **_gain(gains, owner, mask)})
    return rows


def breakdown(pairs: OneStepPairs, attributes: list[dict[str, bool]] | None = None) -> dict:
    """The gain over staying put of ``pairs``, split as the module docstring says."""
    (pred_iou, stay_iou), (pred_in, stay_in) = pairs.ious(), pairs.centres_held()
    gains, owner, n = pred_iou - stay_iou, pairs.owner, len(pairs.pred)
    jumps, both = stay_in & ~pred_in, stay_in & pred_in
    area = np.log(pairs.pred[:, 2] * pairs.pred[:, 3] / (pairs.gt[:, 2] * pairs.gt[:, 3]))
    out = {
        "all": _gain(gains, owner, np.ones(n, dtype=bool)),
        "jumps": {"share": round(float(jumps.mean()), 4), "gain_from_jumps": round(float(gains[jumps].sum() / n), 4)},
        "boxes": {"share": round(float(both.mean()), 4), "iou": round(float(pred_iou[both].mean()), 4),
                  "stay_iou": round(float(stay_iou[both].mean()), 4),
                  "log_area_ratio": round(float(area[both].mean()), 4),
                  "gain_from_boxes": round(float(gains[both].sum() / n), 4)},
        "confidence": {"jumps": _quartiles(pairs.score[jumps]), "others": _quartiles(pairs.score[~jumps])},
        "by_confidence": _terciles(pairs.score, gains, owner),
        "by_motion_stay_iou": _terciles(stay_iou, gains, owner),
        "by_size_sqrt_area": _terciles(np.sqrt(pairs.gt[:, 2] * pairs.gt[:, 3]), gains, owner),
    }
    if attributes:
        by = {}
        for name in sorted(attributes[0]):
            flagged = np.array([attributes[i].get(name, False) for i in owner])
            if 0 < len({i for i in owner if attributes[i].get(name)}) < len(attributes):
                by[name] = {"with": _gain(gains, owner, flagged), "without": _gain(gains, owner, ~flagged)}
        out["by_attribute"] = by
    return out


def main() -> int:
    set_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, action="append", required=True, help="a checkpoint (repeatable)")
    p.add_argument("--data", type=Path, default=Path("runs/demo/data"), help="the demo's benchmarks (made if missing)")
    p.add_argument("--val-set", choices=sorted(VALIDATION_SETS), default="fresh")
    p.add_argument("--val-data", type=Path, default=None, help="default runs/release_eval/<set>_val")
    p.add_argument("--stride", type=int, default=ONE_STEP_STRIDE)
    p.add_argument("--out", type=Path, default=Path("runs/release_eval/curve"),
                   help="where the tracked pairs are cached (release_curve.py --fit's --out)")
    args = p.parse_args()
    data, _ = make_data(args.data, FULL)
    val_root = validation_set_roots(args.val_set, args.val_data)["photo"] / "val"
    attributes = [s.attributes for s in build_dataset("synthetic", val_root)]
    val_split = f"{args.val_set}_photo_val"
    rows = []
    for ckpt in args.checkpoint:  # the pairs of release_curve.py --fit, reused from --out when tracked there
        train = one_step_pairs_cached(ckpt, data["photo"], "synthetic_train", args.out, "photo_train_all", args.stride)
        val = one_step_pairs_cached(ckpt, val_root, "synthetic", args.out, val_split, args.stride)
        rows.append({"checkpoint": str(ckpt), "sha256": file_sha256(ckpt), "photo_train_all": breakdown(train),
                     val_split: breakdown(val, attributes)})
    print(json.dumps({"host": host_stamp(), "stride": args.stride, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
