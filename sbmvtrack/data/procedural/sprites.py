"""Objects of a procedural scene: a soft shape mask over a texture, placed into a frame by an exact
float64 bilinear warp (scale per axis, rotation) and alpha-blended.

OpenCV's float and 8-bit warps dispatch on the CPU's instruction set; this sampler uses only
elementwise float64 arithmetic, ``floor`` and ``rint``, which give the same bits at any SIMD width.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Sprite:
    """An object's appearance at its own resolution: ``rgb`` (h, w, 3) uint8, ``alpha`` (h, w) float64 in [0, 1]."""

    rgb: np.ndarray
    alpha: np.ndarray


def shape_mask(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """An (h, w) uint8 mask (0 / 255) filling most of its box: an ellipse, a rounded box or a blob."""
    mask = np.zeros((h, w), dtype=np.uint8)
    cx, cy, rx, ry = (w - 1) / 2, (h - 1) / 2, (w - 1) / 2, (h - 1) / 2
    kind = int(rng.integers(3))
    if kind == 0:
        cv2.ellipse(mask, (round(cx), round(cy)), (max(1, round(rx)), max(1, round(ry))), 0, 0, 360, 255, -1)
    elif kind == 1:
        r = max(1, round(min(rx, ry) * float(rng.uniform(0.1, 0.6))))
        cv2.rectangle(mask, (r, 0), (w - 1 - r, h - 1), 255, -1)
        cv2.rectangle(mask, (0, r), (w - 1, h - 1 - r), 255, -1)
        for px, py in ((r, r), (w - 1 - r, r), (r, h - 1 - r), (w - 1 - r, h - 1 - r)):
            cv2.circle(mask, (px, py), r, 255, -1)
    else:  # a star-convex blob: radii vary smoothly around the centre
        n = int(rng.integers(7, 15))
        radii = rng.uniform(0.55, 1.0, n)
        pts = [(round(cx + rx * radii[i] * math.cos(2 * math.pi * i / n)),
                round(cy + ry * radii[i] * math.sin(2 * math.pi * i / n))) for i in range(n)]
        cv2.fillPoly(mask, [np.array(pts, dtype=np.int32)], 255)
    return mask


def soft_alpha(mask: np.ndarray, blur: int) -> np.ndarray:
    """A uint8 mask blurred (uint8 Gaussian: fixed-point) into float64 alpha in [0, 1]."""
    if blur > 0:
        k = 2 * blur + 1
        mask = cv2.GaussianBlur(mask, (k, k), 0)
    return mask.astype(np.float64) / 255.0


def _bilinear(src: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sample (h, w[, c]) ``src`` at float64 points; returns the values and a 0/1 inside weight."""
    h, w = src.shape[:2]
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    inside = ((x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)).astype(np.float64)
    xi0 = np.clip(x0, 0, w - 1).astype(np.intp)
    yi0 = np.clip(y0, 0, h - 1).astype(np.intp)
    xi1, yi1 = np.minimum(xi0 + 1, w - 1), np.minimum(yi0 + 1, h - 1)
    s = src.astype(np.float64)
    if s.ndim == 3:
        fx, fy = fx[..., None], fy[..., None]
    top = s[yi0, xi0] * (1.0 - fx) + s[yi0, xi1] * fx
    bottom = s[yi1, xi0] * (1.0 - fx) + s[yi1, xi1] * fx
    return top * (1.0 - fy) + bottom * fy, inside


def place(frame: np.ndarray, sprite: Sprite, centre: tuple[float, float], size: tuple[float, float],
          angle: float, gain: np.ndarray | None = None) -> np.ndarray | None:
    """Blend ``sprite`` into ``frame`` (in place), scaled to ``size`` = (w, h) px, turned by ``angle``
    (radians) about ``centre``; ``gain`` multiplies its colours. Returns the frame-space box (x, y, w, h)
    of the pixels with alpha >= 0.5, or None when none lands in the frame."""
    fh, fw = frame.shape[:2]
    sh, sw = sprite.alpha.shape
    cx, cy = centre
    c, s = math.cos(angle), math.sin(angle)
    half = 0.5 * (abs(size[0] * c) + abs(size[1] * s)), 0.5 * (abs(size[0] * s) + abs(size[1] * c))
    x1, x2 = max(0, math.floor(cx - half[0]) - 1), min(fw, math.ceil(cx + half[0]) + 2)
    y1, y2 = max(0, math.floor(cy - half[1]) - 1), min(fh, math.ceil(cy + half[1]) + 2)
    if x2 <= x1 or y2 <= y1:
        return None
    gx, gy = np.meshgrid(np.arange(x1, x2, dtype=np.float64), np.arange(y1, y2, dtype=np.float64))
    dx, dy = gx - cx, gy - cy
    # inverse map: frame point -> sprite point (un-rotate, then un-scale per axis)
    u = (dx * c + dy * s) * (sw / size[0]) + (sw - 1) / 2
    v = (-dx * s + dy * c) * (sh / size[1]) + (sh - 1) / 2
    a, inside = _bilinear(sprite.alpha, u, v)
    a = a * inside
    rgb, _ = _bilinear(sprite.rgb, u, v)
    if gain is not None:
        rgb = rgb * gain
    region = frame[y1:y2, x1:x2].astype(np.float64)
    blended = region * (1.0 - a[..., None]) + rgb * a[..., None]
    frame[y1:y2, x1:x2] = np.clip(np.rint(blended), 0, 255).astype(np.uint8)
    ys, xs = np.nonzero(a >= 0.5)
    if len(xs) == 0:
        return None
    return np.array([x1 + xs.min(), y1 + ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1],
                    dtype=np.float64)
