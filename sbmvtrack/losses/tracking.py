"""Tracking loss of the centre head: target heatmap, weighted focal loss, GIoU and L1 (Sec. 3.5, Eq. 20).

L_track = L_cls + lambda_GIoU * L_GIoU + lambda_L1 * L_L1, with lambda_GIoU = 2 and lambda_L1 = 5.

Conventions (OSTrack family: OSTrack's public heatmap and box-decoding code):
- The target heatmap lives on the s/16 search grid. The box (x, y, w, h), normalized to the crop, is
  scaled to grid cells; the peak (value 1) sits on ``round(c * grid)`` (torch.round, half-to-even),
  clamped into the grid so that a centre on the far edge still gives one positive cell.
- The Gaussian radius is CornerNet's ``gaussian_radius`` at min overlap 0.7 in the variant used by
  CenterNet / OSTrack, which divides each quadratic root by **2** (not by 2a as in the original
  CornerNet derivation). The radius is truncated to an integer (``int``) and floored at 0, and the
  Gaussian has sigma = (2r + 1) / 6 and is cut to the (2r+1) x (2r+1) window around the peak.
  A 4x4-cell target gives r = 1; a tiny or very elongated one gives r = 0 (a single positive cell).
- The focal loss is CornerNet's penalty-reduced focal loss with alpha = 2, beta = 4, summed over the
  batch and divided by the number of positive (== 1) cells in the batch.
- GIoU and L1 compare the predicted box (decoded by the model at the argmax of its *predicted* score
  map) with the ground truth in normalized xyxy, the ground truth clamped to [0, 1]. L1 is the mean
  absolute error over the 4 coordinates and the batch; L_GIoU is the mean of (1 - GIoU).
- Degenerate boxes (zero or negative width / height, coincident points) never produce NaN: extents are
  clamped at 0 and every ratio has an epsilon in its denominator.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

_EPS = 1e-7


def box_xywh_to_xyxy(box: Tensor) -> Tensor:
    x, y, w, h = box.unbind(-1)
    return torch.stack([x, y, x + w, y + h], dim=-1)


def box_cxcywh_to_xyxy(box: Tensor) -> Tensor:
    cx, cy, w, h = box.unbind(-1)
    return torch.stack([cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h], dim=-1)


# ----------------------------------------------------------------------------------------------
# Target heatmap
# ----------------------------------------------------------------------------------------------


def gaussian_radius(w: Tensor, h: Tensor, min_overlap: float = 0.7) -> Tensor:
    """CornerNet radius (real-valued) for boxes of size w x h, in the divide-by-2 variant."""
    w = w.clamp(min=0.0)
    h = h.clamp(min=0.0)
    b1 = h + w
    c1 = w * h * (1 - min_overlap) / (1 + min_overlap)
    r1 = (b1 + torch.sqrt((b1 * b1 - 4 * c1).clamp(min=0.0))) / 2
    b2 = 2 * (h + w)
    c2 = (1 - min_overlap) * w * h
    r2 = (b2 + torch.sqrt((b2 * b2 - 16 * c2).clamp(min=0.0))) / 2
    a3 = 4 * min_overlap
    b3 = -2 * min_overlap * (h + w)
    c3 = (min_overlap - 1) * w * h
    r3 = (b3 + torch.sqrt((b3 * b3 - 4 * a3 * c3).clamp(min=0.0))) / 2
    return torch.minimum(torch.minimum(r1, r2), r3)


@dataclass
class HeatmapParams:
    center: Tensor  # (B, 2) long: peak cell (ix, iy)
    radius: Tensor  # (B,) long
    sigma: Tensor  # (B,) float: (2r + 1) / 6


def heatmap_params(boxes_xywh: Tensor, grid: int, min_overlap: float = 0.7) -> HeatmapParams:
    """Peak cell, integer radius and sigma of each box's target Gaussian on a ``grid`` x ``grid`` map."""
    cells = boxes_xywh.detach().float() * grid
    wh = cells[:, 2:].clamp(min=0.0)
    centre = (cells[:, :2] + 0.5 * wh).round().clamp(0, grid - 1).long()
    radius = gaussian_radius(wh[:, 0], wh[:, 1], min_overlap).floor().clamp(min=0).long()
    sigma = (2 * radius + 1).float() / 6
    return HeatmapParams(centre, radius, sigma)


def target_heatmap(boxes_xywh: Tensor, grid: int, min_overlap: float = 0.7) -> Tensor:
    """(B, 1, grid, grid) Gaussian target heatmap of normalized (x, y, w, h) boxes."""
    p = heatmap_params(boxes_xywh, grid, min_overlap)
    coords = torch.arange(grid, device=boxes_xywh.device)
    dx = coords[None, None, :] - p.center[:, 0, None, None]  # (B, 1, W)
    dy = coords[None, :, None] - p.center[:, 1, None, None]  # (B, H, 1)
    r = p.radius[:, None, None]
    inside = (dx.abs() <= r) & (dy.abs() <= r)
    sig = p.sigma[:, None, None]
    g = torch.exp(-(dx * dx + dy * dy).float() / (2 * sig * sig))
    return (g * inside).unsqueeze(1)


# ----------------------------------------------------------------------------------------------
# Loss terms
# ----------------------------------------------------------------------------------------------


def focal_loss(pred: Tensor, target: Tensor, alpha: float = 2.0, beta: float = 4.0) -> Tensor:
    """Penalty-reduced focal loss, normalized by the number of positive cells in the batch."""
    pred = pred.float().clamp(1e-6, 1 - 1e-6)
    pos = target.eq(1).float()
    neg = 1.0 - pos
    pos_loss = torch.log(pred) * (1 - pred).pow(alpha) * pos
    neg_loss = torch.log(1 - pred) * pred.pow(alpha) * (1 - target).pow(beta) * neg
    num_pos = pos.sum()
    return -(pos_loss.sum() + neg_loss.sum()) / num_pos.clamp(min=1.0)


def giou(boxes1: Tensor, boxes2: Tensor) -> tuple[Tensor, Tensor]:
    """Element-wise (GIoU, IoU) of xyxy boxes; inverted or empty boxes count as zero area."""
    area1 = (boxes1[..., 2] - boxes1[..., 0]).clamp(min=0) * (boxes1[..., 3] - boxes1[..., 1]).clamp(min=0)
    area2 = (boxes2[..., 2] - boxes2[..., 0]).clamp(min=0) * (boxes2[..., 3] - boxes2[..., 1]).clamp(min=0)
    lt = torch.maximum(boxes1[..., :2], boxes2[..., :2])
    rb = torch.minimum(boxes1[..., 2:], boxes2[..., 2:])
    inter_wh = (rb - lt).clamp(min=0)
    inter = inter_wh[..., 0] * inter_wh[..., 1]
    union = area1 + area2 - inter
    iou = inter / (union + _EPS)
    lt_c = torch.minimum(boxes1[..., :2], boxes2[..., :2])
    rb_c = torch.maximum(boxes1[..., 2:], boxes2[..., 2:])
    enc_wh = (rb_c - lt_c).clamp(min=0)
    enclose = enc_wh[..., 0] * enc_wh[..., 1]
    return iou - (enclose - union) / (enclose + _EPS), iou


def _mean_over(values: Tensor, keep: Tensor) -> Tensor:
    """Mean of per-box ``values`` over the boxes where ``keep`` (B,) bool is set (0 when none is)."""
    weight = keep.to(values.dtype)
    return (values * weight).sum() / weight.sum().clamp(min=1.0)


def giou_loss(pred_xyxy: Tensor, gt_xyxy: Tensor, keep: Tensor | None = None) -> Tensor:
    """Mean of (1 - GIoU), over every box or over those where ``keep`` is set."""
    g, _ = giou(pred_xyxy, gt_xyxy)
    return (1.0 - g).mean() if keep is None else _mean_over(1.0 - g, keep)


def l1_loss(pred_xyxy: Tensor, gt_xyxy: Tensor, keep: Tensor | None = None) -> Tensor:
    """Mean absolute error of the 4 coordinates, over every box or over those where ``keep`` is set."""
    if keep is None:
        return F.l1_loss(pred_xyxy, gt_xyxy, reduction="mean")
    return _mean_over((pred_xyxy - gt_xyxy).abs().mean(-1), keep)


# ----------------------------------------------------------------------------------------------
# Combined
# ----------------------------------------------------------------------------------------------


@dataclass
class TrackingTerms:
    total: Tensor
    cls: Tensor
    giou: Tensor
    l1: Tensor


def _check_host_boxes(gt_boxes_xywh: Tensor) -> None:
    # Reading a tensor's values waits for its device, so this runs on host tensors only: on a GPU a
    # non-finite box makes a NaN loss, which the trainer skips and counts without that wait.
    if not torch.isfinite(gt_boxes_xywh).all():
        raise ValueError("tracking loss: batch key 'x_box' holds non-finite values")


def tracking_loss(
    score_map: Tensor,
    pred_boxes_cxcywh: Tensor,
    gt_boxes_xywh: Tensor,
    giou_weight: float = 2.0,
    l1_weight: float = 5.0,
    focal_alpha: float = 2.0,
    focal_beta: float = 4.0,
    min_overlap: float = 0.7,
    positive: Tensor | None = None,
) -> TrackingTerms:
    """L_track of one batch: ``score_map`` (B, 1, g, g), predicted (cx, cy, w, h), GT (x, y, w, h).

    ``positive`` (B,) bool marks the pairs whose templates show the search crop's target; the others
    (negative pairs) get an all-zero heatmap and no GIoU / L1 term, which average over the positives.
    """
    if gt_boxes_xywh.device.type == "cpu":
        _check_host_boxes(gt_boxes_xywh)
    grid = score_map.shape[-1]
    heat = target_heatmap(gt_boxes_xywh, grid, min_overlap).to(score_map.dtype)
    if positive is not None:
        heat = heat * positive.view(-1, 1, 1, 1).to(heat.dtype)
    cls = focal_loss(score_map, heat, focal_alpha, focal_beta)
    pred_xyxy = box_cxcywh_to_xyxy(pred_boxes_cxcywh.float())
    gt_xyxy = box_xywh_to_xyxy(gt_boxes_xywh.float()).clamp(0.0, 1.0)
    lg = giou_loss(pred_xyxy, gt_xyxy, positive)
    ll1 = l1_loss(pred_xyxy, gt_xyxy, positive)
    return TrackingTerms(cls + giou_weight * lg + l1_weight * ll1, cls, lg, ll1)
