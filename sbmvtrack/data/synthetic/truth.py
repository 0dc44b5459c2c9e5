"""Ground truth of a synthetic sequence: per-frame boxes, visibility and the 12 UAV123 attributes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .motion import Style
from .scene import Occluder, Placed, occlusion_alpha

VISIBLE_MIN = 0.15  # a target with less of itself visible is absent
UAV123_ATTRIBUTES = ["SV", "ARC", "LR", "FM", "FOC", "POC", "OV", "BC", "IV", "VC", "CM", "SOB"]


@dataclass
class Truth:
    """Per-frame ground truth of the target."""

    drawn: np.ndarray  # (n, 4) the drawn rectangle, possibly outside the frame
    box: np.ndarray  # (n, 4) clipped to the frame, NaN when absent
    in_frame: np.ndarray  # (n,) fraction of the target inside the frame
    unoccluded: np.ndarray  # (n,) fraction of the target inside the frame and not occluded
    occluded_only: np.ndarray  # (n,) unoccluded / in-frame part


def _visibility(placed: Placed, occluders: list[Occluder], cam: np.ndarray) -> tuple[float, float]:
    mask = placed.alpha > 0.5
    total = max(1, int(mask.sum()))
    if placed.frame_win is None:
        return 0.0, 0.0
    fx0, fy0, fx1, fy1 = placed.frame_win
    sx, sy = placed.sprite_xy
    inside = mask[sy : sy + fy1 - fy0, sx : sx + fx1 - fx0]
    occ = occlusion_alpha(occluders, cam, placed.frame_win) >= 0.5
    return float(inside.sum()) / total, float((inside & ~occ).sum()) / total


def _clip_box(box: tuple[int, int, int, int], size: tuple[int, int]) -> np.ndarray:
    x0, y0, w, h = box
    x1, y1 = min(size[0], x0 + w), min(size[1], y0 + h)
    x0, y0 = max(0, x0), max(0, y0)
    return np.array([x0, y0, max(0, x1 - x0), max(0, y1 - y0)], np.float64)


def record_frame(truth: Truth, t: int, placed: Placed, occluders: list[Occluder], cam: np.ndarray,
            box: tuple[int, int, int, int], size: tuple[int, int]) -> None:
    in_frame, unoccluded = _visibility(placed, occluders, cam)
    truth.drawn[t] = box
    truth.in_frame[t] = in_frame
    truth.unoccluded[t] = unoccluded
    truth.occluded_only[t] = unoccluded / in_frame if in_frame > 0 else 0.0
    if unoccluded >= VISIBLE_MIN:
        truth.box[t] = _clip_box(box, size)


def attributes(truth: Truth, style: Style, cam: np.ndarray) -> dict[str, bool]:
    """The 12 UAV123 attributes, computed from the sequence (UAV123's definitions where they exist)."""
    ok = np.isfinite(truth.box[:, 0])
    b = truth.drawn
    area = b[:, 2] * b[:, 3]
    scale = np.sqrt(area[ok] / area[0])
    aspect = (b[ok, 2] / b[ok, 3]) / (b[0, 2] / b[0, 3])
    centres = b[:, :2] + b[:, 2:] / 2
    d = np.diff(centres, axis=0)
    step = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])  # written out: a library norm's order is its own
    both = ok[1:] & ok[:-1]
    cam_step = np.abs(np.diff(cam, axis=0)).max() if len(cam) > 1 else 0
    return {
        "SV": bool(((scale > 2) | (scale < 0.5)).any()),
        "ARC": bool(((aspect > 2) | (aspect < 0.5)).any()),
        "LR": bool((truth.box[ok, 2] * truth.box[ok, 3] < 400).any()),
        "FM": bool((step[both] > 20).any()),
        "FOC": bool(((truth.in_frame >= VISIBLE_MIN) & (truth.occluded_only < VISIBLE_MIN)).any()),
        "POC": bool(((truth.occluded_only < 0.85) & (truth.unoccluded >= VISIBLE_MIN)).any()),
        "OV": bool((truth.in_frame < 0.999).any()),
        "BC": style.clutter,
        "IV": style.illumination,
        "VC": False,
        "CM": bool(cam_step >= 2),
        "SOB": style.distractors > 0,
    }
