"""One-pass evaluation (OPE) metrics: success AUC, precision and normalized precision.

Pure functions over arrays of boxes; no file, dataset or plotting code lives here.

Definitions (shared by the toolkits this family is compared with):

- Boxes are ``(x, y, w, h)`` in pixels; IoU is computed on continuous boxes.
- The centre of a box is ``x + (w - 1)/2`` (and ``y + (h - 1)/2``); the centre location error (CLE) is
  the Euclidean distance between centres; the normalized CLE divides each coordinate difference by
  the ground-truth width / height first.
- Success curve: for each of the 21 thresholds theta = 0, 0.05, ..., 1 the fraction of frames with
  IoU > theta (strictly). Success AUC is the mean of that curve.
- Precision curve: the fraction of frames with CLE <= t for t = 0..50 px; *precision* is t = 20 px.
- Normalized precision curve: the same for the normalized CLE, t = 0, 0.01, ..., 0.5; reported at 0.2.
- The first frame's prediction is replaced by the ground truth and counted (every toolkit does this).
- Scores are computed per sequence, then averaged over sequences with equal weight.

Invalid ground truth (a NaN row, or w <= 0, or h <= 0) is where toolkits disagree; ``convention``:

- ``ostrack``: the pytracking code used by OSTrack, AVTrack and ORTrack (the paper's comparison table).
  Invalid frames stay in the denominator. Success: a miss. Normalized precision: a hit. Precision: a
  miss, except for datasets tagged ``uav`` (``uav_tag=True``; pytracking tags UAV123 so), where they
  are hits. A prediction with w or h exactly 0 is replaced by the previous frame's prediction, as
  pytracking does.
- ``exclude-invalid``: invalid frames are removed from numerator and denominator (got10k's UAV123
  experiment does this for NaN rows). A sequence with no valid frame has NaN scores and is left out
  of the averages.
- ``pysot``: the pysot toolkit. Success: invalid frames are misses. Precision: frames whose GT centre
  is not positive (NaN rows included) are hits; the normalized error divides by ``gt_wh + 1e-16``.

Predictions that are NaN or have a negative size (foreign result files) count as misses everywhere.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

CONVENTIONS = ("ostrack", "exclude-invalid", "pysot")

IOU_THRESHOLDS = np.arange(21) / 20.0  # 0, 0.05, ..., 1 (exact decimal thresholds)
PRECISION_THRESHOLDS = np.arange(51, dtype=np.float64)  # px
NORM_PRECISION_THRESHOLDS = np.arange(51) / 100.0
PRECISION_AT = 20.0
NORM_PRECISION_AT = 0.2
_PREC_IDX = int(np.flatnonzero(PRECISION_THRESHOLDS == PRECISION_AT)[0])
_NORM_PREC_IDX = int(np.flatnonzero(NORM_PRECISION_THRESHOLDS == NORM_PRECISION_AT)[0])


def _as_boxes(boxes: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(boxes, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{what}: expected an (N, 4) array of x, y, w, h, got shape {arr.shape}")
    return arr


def valid_gt(gt: np.ndarray) -> np.ndarray:
    """(N,) bool: the GT row is finite and has w > 0 and h > 0."""
    gt = _as_boxes(gt, "gt")
    with np.errstate(invalid="ignore"):
        return np.isfinite(gt).all(axis=1) & (gt[:, 2] > 0) & (gt[:, 3] > 0)


def iou(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-row IoU of continuous boxes; 0 where the union is empty, NaN where a row is NaN."""
    pred, gt = _as_boxes(pred, "pred"), _as_boxes(gt, "gt")
    with np.errstate(invalid="ignore", divide="ignore"):
        ix = np.minimum(pred[:, 0] + pred[:, 2], gt[:, 0] + gt[:, 2]) - np.maximum(pred[:, 0], gt[:, 0])
        iy = np.minimum(pred[:, 1] + pred[:, 3], gt[:, 1] + gt[:, 3]) - np.maximum(pred[:, 1], gt[:, 1])
        inter = np.clip(ix, 0, None) * np.clip(iy, 0, None)
        union = pred[:, 2] * pred[:, 3] + gt[:, 2] * gt[:, 3] - inter
        out = np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
    out[~(np.isfinite(pred).all(1) & np.isfinite(gt).all(1))] = np.nan
    return np.clip(out, 0.0, 1.0)


def centers(boxes: np.ndarray) -> np.ndarray:
    """(N, 2) centres ``x + (w - 1)/2, y + (h - 1)/2``."""
    boxes = _as_boxes(boxes, "boxes")
    return boxes[:, :2] + 0.5 * (boxes[:, 2:] - 1.0)


def center_error(pred: np.ndarray, gt: np.ndarray, normalized: bool = False) -> np.ndarray:
    """Per-row centre location error in px, or divided per axis by the GT w, h when ``normalized``."""
    diff = centers(pred) - centers(gt)
    if normalized:
        with np.errstate(invalid="ignore", divide="ignore"):
            diff = diff / _as_boxes(gt, "gt")[:, 2:]
    return np.sqrt((diff**2).sum(axis=1))


class _Headline:
    """Headline values read off the curves (fractions in 0..1)."""

    success_curve: np.ndarray
    precision_curve: np.ndarray
    norm_precision_curve: np.ndarray

    @property
    def success_auc(self) -> float:
        return float(np.mean(self.success_curve))

    @property
    def precision(self) -> float:
        return float(self.precision_curve[_PREC_IDX])

    @property
    def norm_precision(self) -> float:
        return float(self.norm_precision_curve[_NORM_PREC_IDX])


@dataclass
class SequenceScores(_Headline):
    """Curves of one sequence (fractions in 0..1) and the headline values derived from them."""

    name: str
    success_curve: np.ndarray  # over IOU_THRESHOLDS
    precision_curve: np.ndarray  # over PRECISION_THRESHOLDS
    norm_precision_curve: np.ndarray  # over NORM_PRECISION_THRESHOLDS
    n_frames: int
    n_counted: int  # frames in the denominator (== n_frames except under exclude-invalid)
    convention: str


def _hold_zero_size(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """pytracking: a prediction with w or h == 0 takes the previous frame's box (GT row not NaN)."""
    pred = pred.copy()
    gt_nan = np.isnan(gt).any(axis=1)
    for i in range(1, len(pred)):
        if (pred[i, 2:] == 0).any() and not gt_nan[i]:
            pred[i] = pred[i - 1]
    return pred


def _curve(values: np.ndarray, thresholds: np.ndarray, greater: bool, counted: np.ndarray) -> np.ndarray:
    n = int(counted.sum())
    if n == 0:
        return np.full(len(thresholds), np.nan)
    v = values[counted][:, None]
    hits = v > thresholds[None, :] if greater else v <= thresholds[None, :]
    return hits.sum(axis=0) / n


def _pysot_errors(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """pysot: errors only where the GT centre is positive, else -1 (a hit at every threshold)."""
    gc, pc = centers(gt), centers(pred)
    with np.errstate(invalid="ignore", divide="ignore"):
        ce = np.sqrt(((pc - gc) ** 2).sum(axis=1))
        ce = np.where((gc > 0).all(axis=1), ce, -1.0)
        wh = gt[:, 2:] + 1e-16
        gn, pn = gc / wh, pc / wh
        nce = np.sqrt(((pn - gn) ** 2).sum(axis=1))
        nce = np.where((gn > 0).all(axis=1), nce, -1.0)
    return ce, nce


def evaluate_sequence(
    pred: np.ndarray, gt: np.ndarray, convention: str = "ostrack", uav_tag: bool = False, name: str = ""
) -> SequenceScores:
    """Score one sequence's predicted boxes against its GT under an invalid-GT ``convention``."""
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown convention '{convention}' (choose from {', '.join(CONVENTIONS)})")
    label = name or "sequence"
    pred, gt = _as_boxes(pred, f"{label}: prediction"), _as_boxes(gt, f"{label}: gt")
    if len(pred) != len(gt) or len(gt) == 0:
        raise ValueError(f"{label}: {len(pred)} predicted boxes for {len(gt)} GT frames")
    pred = pred.copy()
    pred[0] = gt[0]  # the first frame is the initialization: set to GT and counted
    valid = valid_gt(gt)
    if convention == "ostrack":
        pred = _hold_zero_size(pred, gt)
    with np.errstate(invalid="ignore"):
        pred_bad = ~np.isfinite(pred).all(axis=1) | (pred[:, 2:] < 0).any(axis=1)
    overlap = iou(pred, gt)
    overlap[~valid] = -1.0
    if convention == "pysot":
        ce, nce = _pysot_errors(pred, gt)
    else:
        ce, nce = center_error(pred, gt), center_error(pred, gt, normalized=True)
        ce[~valid] = -1.0 if (convention == "ostrack" and uav_tag) else np.inf
        nce[~valid] = -1.0
    overlap[pred_bad] = -1.0
    ce[pred_bad & valid], nce[pred_bad & valid] = np.inf, np.inf
    counted = valid if convention == "exclude-invalid" else np.ones(len(gt), dtype=bool)
    return SequenceScores(
        name=name,
        success_curve=_curve(overlap, IOU_THRESHOLDS, True, counted),
        precision_curve=_curve(ce, PRECISION_THRESHOLDS, False, counted),
        norm_precision_curve=_curve(nce, NORM_PRECISION_THRESHOLDS, False, counted),
        n_frames=len(gt),
        n_counted=int(counted.sum()),
        convention=convention,
    )


@dataclass
class Summary(_Headline):
    """Equal-weight mean over sequences (fractions in 0..1); sequences with NaN scores are left out."""

    success_curve: np.ndarray
    precision_curve: np.ndarray
    norm_precision_curve: np.ndarray
    n_sequences: int
    n_scored: int


def summarize(scores: list[SequenceScores]) -> Summary:
    """Average per-sequence curves with equal weight per sequence."""
    scored = [s for s in scores if np.isfinite(s.success_curve).all()]

    def mean(attr: str, size: int) -> np.ndarray:
        if not scored:
            return np.full(size, np.nan)
        return np.mean([getattr(s, attr) for s in scored], axis=0)

    return Summary(
        success_curve=mean("success_curve", len(IOU_THRESHOLDS)),
        precision_curve=mean("precision_curve", len(PRECISION_THRESHOLDS)),
        norm_precision_curve=mean("norm_precision_curve", len(NORM_PRECISION_THRESHOLDS)),
        n_sequences=len(scores),
        n_scored=len(scored),
    )


def paired_difference(a: Mapping[str, float], b: Mapping[str, float]) -> tuple[float, float]:
    """Mean and standard error over sequences of ``a[n] - b[n]``: two trackers' (or checkpoints') per-sequence
    scores on the same sequences. A mean gap is only as clear as this s.e. on a split of few sequences."""
    if set(a) != set(b) or len(a) < 2:
        raise ValueError(f"a paired difference needs the same two or more sequences on both sides, "
                         f"got {sorted(a)} and {sorted(b)}")
    diffs = np.array([a[n] - b[n] for n in sorted(a)], dtype=np.float64)
    return float(diffs.mean()), float(diffs.std(ddof=1) / np.sqrt(len(diffs)))
