"""One-step diagnostics of a trained network, apart from the online tracker's feedback loop.

``size_bias`` is the mean of log(pred / GT) of the box width and height (0 = unbiased, +0.1 = 10.5 %
too large), with the mean IoU of the same predictions. It is measured in two places so that a
mismatch between training labels and inference decoding shows up as a difference between them:

- ``training_pairs``: samples drawn by the training sampler (jittered search crops, augmentation), the
  network in eval mode, the box decoded at the argmax of the raw score map, as the losses see it;
- ``gt_crops``: test frames cropped exactly as the online tracker crops them (factor
  ``model.search_factor``), but centred on the frame's ground-truth box, with the templates cut at the
  first frame's box; the box is decoded from the Hann-windowed map, as the tracker decodes it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from sbmvtrack.data.datasets.base import Sequence
from sbmvtrack.data.images import read_image_rgb
from sbmvtrack.data.processing import Crop, crop_square, normalize_image
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.models.head import decode_boxes
from sbmvtrack.tracking.online import OnlineTracker, crop_box_to_image, window_score


@dataclass(frozen=True)
class SizeBias:
    log_w: float  # mean log(pred_w / gt_w)
    log_h: float
    iou: float  # mean IoU of the one-step predictions
    samples: int

    def to_dict(self) -> dict[str, float | int]:
        # log_aspect: mean log of (pred w/h) / (GT w/h); 0 keeps the aspect, -0.5 is 40 % too narrow
        return {"log_w": round(self.log_w, 4), "log_h": round(self.log_h, 4),
                "log_aspect": round(self.log_w - self.log_h, 4), "iou": round(self.iou, 4), "samples": self.samples}


def _iou_xywh(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    x1 = np.maximum(a[:, 0], b[:, 0])
    y1 = np.maximum(a[:, 1], b[:, 1])
    x2 = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2])
    y2 = np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    union = a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter
    return inter / np.maximum(union, 1e-12)


def _summarize(pred: np.ndarray, gt: np.ndarray) -> SizeBias:
    """``pred`` and ``gt`` are (n, 4) x, y, w, h boxes in one coordinate frame."""
    ratio = np.log(np.maximum(pred[:, 2:], 1e-9) / np.maximum(gt[:, 2:], 1e-9))
    return SizeBias(float(ratio[:, 0].mean()), float(ratio[:, 1].mean()), float(_iou_xywh(pred, gt).mean()),
                    len(pred))


def _cxcywh_to_xywh(b: np.ndarray) -> np.ndarray:
    return np.concatenate([b[:, :2] - 0.5 * b[:, 2:], b[:, 2:]], axis=1)


@torch.inference_mode()
def bias_on_training_pairs(model: nn.Module, cfg: Config, pairs: int = 64, seed: int = 1234,
                           batch: int = 16) -> SizeBias:
    """Size bias on ``pairs`` samples of the config's training sampler (network in eval mode)."""
    from sbmvtrack.data.loader import build_train_dataset

    dataset = build_train_dataset(cfg.data, cfg.model, seed)
    pairs = min(pairs, len(dataset))
    model.eval()
    preds, gts = [], []
    for start in range(0, pairs, batch):
        items = [dataset[i] for i in range(start, min(pairs, start + batch))]
        views = {k: torch.stack([it[k] for it in items]) for k in ("z1", "z2", "x")}
        out = model(views["z1"], views["z2"], views["x"])
        preds.append(_cxcywh_to_xywh(out["pred_boxes"].double().numpy()))
        gts.append(torch.stack([it["x_box"] for it in items]).double().numpy())
    return _summarize(np.concatenate(preds), np.concatenate(gts))


def _valid(box: np.ndarray) -> bool:
    """A box to measure against: finite, with a positive width and height."""
    return bool(np.isfinite(box).all() and box[2] > 0 and box[3] > 0)


GtCrop = tuple[Tensor, Tensor, Crop, np.ndarray]


def gt_crops(cfg: Config, sequences: list[Sequence], stride: int = 10) -> Iterator[GtCrop]:
    """(template z1, search x, its crop, ground truth) for every ``stride``-th visible frame of each
    sequence: the template from frame 0, the search crop centred on the ground truth (no tracker feedback)."""
    m_cfg = cfg.model
    for seq in sequences:
        z = crop_square(read_image_rgb(seq.frames[0]), seq.boxes[0], m_cfg.template_factor, m_cfg.template_size)
        z1 = torch.from_numpy(normalize_image(z.image)).unsqueeze(0)
        for k in range(stride, len(seq), stride):
            gt = seq.boxes[k]
            if not _valid(gt):
                continue
            crop = crop_square(read_image_rgb(seq.frames[k]), gt, m_cfg.search_factor, m_cfg.search_size)
            yield z1, torch.from_numpy(normalize_image(crop.image)).unsqueeze(0), crop, gt


@torch.inference_mode()
def bias_on_gt_crops(model: nn.Module, cfg: Config, sequences: list[Sequence], stride: int = 10) -> SizeBias:
    """Size bias on every ``stride``-th visible frame, search crop centred on the ground truth."""
    model.eval()
    m_cfg = cfg.model
    preds, gts = [], []
    for z1, x, crop, gt in gt_crops(cfg, sequences, stride):
        out = model(z1, z1, x)
        score = window_score(out["score_map"], cfg.tracker)
        pred = decode_boxes(score, out["size_map"], out["offset_map"])[0].double().numpy()
        preds.append(crop_box_to_image(pred, crop, m_cfg.search_size))
        gts.append(gt)
    if not preds:
        raise ValueError("no visible frames to measure the size bias on")
    return _summarize(np.stack(preds), np.stack(gts))


@dataclass(frozen=True)
class OneStep:
    """The online tracker one frame at a time, each search centred on the previous frame's ground truth."""

    iou: float  # mean IoU of the tracker's box
    centre_hits: float  # share of frames whose centre is within half the GT box of the GT centre (per axis)
    stay_iou: float  # the same two for "the box stays where it was" (the previous frame's GT box)
    stay_centre_hits: float
    frames: int
    # standard error of iou - stay_iou, clustered by sequence (the pairs of one sequence are not independent)
    gain_se: float = float("nan")

    def to_dict(self) -> dict[str, float | int | None]:
        """Rounded, and JSON-safe: an undefined standard error (one sequence) is None, not NaN."""
        return {k: (None if np.isnan(v) else round(v, 4)) if isinstance(v, float) else v
                for k, v in self.__dict__.items()}


def _centre_hits(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    return np.all(np.abs(pred[:, :2] + 0.5 * pred[:, 2:] - gt[:, :2] - 0.5 * gt[:, 2:]) <= 0.5 * gt[:, 2:], axis=1)


def clustered_se(values: np.ndarray, groups: np.ndarray) -> float:
    """Standard error of ``values.mean()`` with the values of one group correlated (cluster-robust):
    sqrt(sum over groups of the squared sum of deviations) / n; nan for fewer than two groups."""
    labels = np.unique(groups)
    if len(labels) < 2:
        return float("nan")
    dev = values - values.mean()
    sums = np.array([dev[groups == g].sum() for g in labels])
    return float(np.sqrt((sums**2).sum() * len(labels) / (len(labels) - 1)) / len(values))


@dataclass(frozen=True)
class OneStepPairs:
    """The frame pairs of :func:`one_step_pairs`, one row each (boxes x, y, w, h in pixels)."""

    pred: np.ndarray  # the tracker's box on frame k
    gt: np.ndarray  # the true box on frame k
    stay: np.ndarray  # the true box on frame k - 1, where the search was centred
    owner: np.ndarray  # index of the pair's sequence
    score: np.ndarray  # the tracker's confidence on frame k (the windowed peak of its score map)

    def ious(self) -> tuple[np.ndarray, np.ndarray]:
        """Per pair: the IoU of the tracker's box and that of staying put, against the true box."""
        return _iou_xywh(self.pred, self.gt), _iou_xywh(self.stay, self.gt)

    def centres_held(self) -> tuple[np.ndarray, np.ndarray]:
        """Per pair: whether the tracker's box and the box that stays put hold the true centre (see OneStep)."""
        return _centre_hits(self.pred, self.gt), _centre_hits(self.stay, self.gt)

    def to_dict(self) -> dict:
        """JSON-ready lists (floats written in full, so :meth:`from_dict` gives back the same arrays)."""
        return {name: getattr(self, name).tolist() for name in ("pred", "gt", "stay", "owner", "score")}

    @classmethod
    def from_dict(cls, value: dict) -> OneStepPairs:
        boxes = (np.asarray(value[k], dtype=np.float64).reshape(-1, 4) for k in ("pred", "gt", "stay"))
        return cls(*boxes, np.asarray(value["owner"], dtype=np.int64), np.asarray(value["score"], dtype=np.float64))

    def summary(self) -> OneStep:
        (iou, stay_iou), (hits, stay_hits) = self.ious(), self.centres_held()
        return OneStep(float(iou.mean()), float(hits.mean()), float(stay_iou.mean()), float(stay_hits.mean()),
                       len(self.pred), clustered_se(iou - stay_iou, self.owner))


def one_step_pairs(model: nn.Module, cfg: Config, sequences: list[Sequence], stride: int = 5) -> OneStepPairs:
    """Every ``stride``-th frame tracked from the previous frame's ground truth (templates from frame 0)."""
    preds, gts, previous, owners, scores = [], [], [], [], []
    for index, seq in enumerate(sequences):
        tracker = OnlineTracker(model, cfg.tracker, cfg.model, record_rates=False)
        tracker.init(read_image_rgb(seq.frames[0]), seq.boxes[0])
        for k in range(1, len(seq), stride):
            if not (_valid(seq.boxes[k]) and _valid(seq.boxes[k - 1])):
                continue
            tracker.state = np.asarray(seq.boxes[k - 1], dtype=np.float64).copy()
            box, score = tracker.track(read_image_rgb(seq.frames[k]))
            preds.append(box)
            scores.append(score)
            gts.append(seq.boxes[k])
            previous.append(seq.boxes[k - 1])
            owners.append(index)
    if not preds:
        raise ValueError("no pair of visible frames to track one step on")
    pred, gt, stay = (np.asarray(a, dtype=np.float64) for a in (preds, gts, previous))
    return OneStepPairs(pred, gt, stay, np.asarray(owners, dtype=np.int64), np.asarray(scores, dtype=np.float64))


def one_step_tracking(model: nn.Module, cfg: Config, sequences: list[Sequence], stride: int = 5) -> OneStep:
    """The summary of :func:`one_step_pairs`.

    Free of the feedback loop, this says whether the network moves the box towards the target or away
    from it: a tracker that does worse than ``stay_*`` loses a target that it had in view."""
    return one_step_pairs(model, cfg, sequences, stride).summary()
