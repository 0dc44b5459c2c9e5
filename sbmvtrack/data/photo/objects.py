"""Objects cut from real photographs: a region of a photo behind a soft superellipse mask, drawn at any
size, aspect and in-plane angle.

Targets, distractors, static clutter and occluders are all made this way, from the same photos as the
ground, so that no cue but the target's own appearance (not a colour, an edge, a shape or a sharpness)
tells the target from the rest of the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from sbmvtrack.data.synthetic.appearance import Sprite
from sbmvtrack.data.synthetic.portable import hsv_to_bgr, ipow, root, sample_affine

CANDIDATES = 6  # regions tried per object; the textured ones are kept
MIN_TEXTURE = 10.0  # grey-level s.d. below which a region is featureless (sky, a wall)


@dataclass(frozen=True)
class Region:
    """A region of a photo: centre and native size in the photo's pixels."""

    photo: np.ndarray
    cx: float
    cy: float
    w: float
    h: float


def _mean_std(values: np.ndarray) -> tuple[float, float]:
    """Mean and s.d. of uint8 values from exact integer sums (a float reduction's order, and so its last
    bit, may depend on the CPU; these decide which region becomes an object)."""
    v = values.astype(np.int64).ravel()
    n, total, squares = v.size, int(v.sum()), int((v * v).sum())
    return total / n, math.sqrt((n * squares - total * total) / (n * n))


def saliency(region: Region) -> float:
    """Mean saturation plus brightness contrast, both on a 0..1 scale."""
    x0, y0 = int(region.cx - region.w / 2), int(region.cy - region.h / 2)
    patch = region.photo[y0 : y0 + int(region.h), x0 : x0 + int(region.w)]
    hsv = cv2.cvtColor(patch, cv2.COLOR_BGR2HSV)
    return _mean_std(hsv[:, :, 1])[0] / 255.0 + _mean_std(hsv[:, :, 2])[1] / 128.0


def _texture(photo: np.ndarray, cx: float, cy: float, w: float, h: float) -> float:
    x0, y0 = int(cx - w / 2), int(cy - h / 2)
    return _mean_std(cv2.cvtColor(photo[y0 : y0 + int(h), x0 : x0 + int(w)], cv2.COLOR_BGR2GRAY))[1]


def pick_regions(rng: np.random.Generator, photo: np.ndarray, aspect: float, native_side: float) -> list[Region]:
    """Up to CANDIDATES textured regions of ``photo`` of the given aspect (w/h) and geometric-mean side,
    each far enough from the border to be rotated without leaving the photo."""
    ph, pw = photo.shape[:2]
    w, h = native_side * math.sqrt(aspect), native_side / math.sqrt(aspect)
    half = 0.5 * math.hypot(w, h) + 2
    if 2 * half >= min(pw, ph):  # the photo is too small for this side: shrink the region
        scale = (min(pw, ph) - 4) / (2 * half)
        w, h, half = w * scale, h * scale, half * scale
    out = []
    for _ in range(CANDIDATES):
        cx, cy = rng.uniform(half, pw - half), rng.uniform(half, ph - half)
        out.append((Region(photo, cx, cy, w, h), _texture(photo, cx, cy, w, h)))
    textured = [r for r, t in out if t >= MIN_TEXTURE]
    return textured or [max(out, key=lambda rt: rt[1])[0]]


@dataclass
class PhotoObject:
    """A photo region drawn through a superellipse mask |x|^p + |y|^p <= 1 with a soft edge."""

    region: Region
    power: float  # 2: ellipse; large: rounded rectangle
    feather: float  # edge width in output pixels
    boost: float = 1.0  # saturation gain (1: as photographed)

    def sprite(self, w: float, h: float, angle: float) -> Sprite:
        """The object at output size w x h (before rotation), rotated by ``angle`` radians; the sprite's
        canvas bounds the rotated object."""
        c, s = math.cos(angle), math.sin(angle)
        cw = int(math.ceil(abs(w * c) + abs(h * s))) + 2
        ch = int(math.ceil(abs(w * s) + abs(h * c))) + 2
        r = self.region
        sx, sy = r.w / w, r.h / h  # native pixels per output pixel
        shrink = max(sx, sy)
        sigma = 0.45 * shrink if shrink > 1.3 else 0.0  # low-pass before sampling down, as INTER_AREA would
        src, (ox, oy) = self._window(sigma)
        # output canvas q -> object frame (u, v) = R(-angle)(q - q0) -> photo = S (u, v) + centre, in Python
        # floats (a numpy matmul may go to the BLAS, whose kernel depends on the CPU)
        qx0, qy0 = (cw - 1) / 2, (ch - 1) / 2
        m = np.array([[c * sx, s * sx, r.cx - ox - (c * sx * qx0 + s * sx * qy0)],
                      [-s * sy, c * sy, r.cy - oy - (c * sy * qy0 - s * sy * qx0)]])
        bgr = sample_affine(src, m, (cw, ch))  # not cv2.warpAffine, whose 8-bit result depends on the CPU
        if self.boost != 1.0:
            bgr = _saturate(bgr, self.boost)
        return Sprite(bgr.astype(np.float32), self._alpha(cw, ch, w, h, c, s))

    def _window(self, sigma: float) -> tuple[np.ndarray, tuple[int, int]]:
        """The part of the photo the object samples (blurred by ``sigma``) and its top-left."""
        r = self.region
        half = int(0.5 * math.hypot(r.w, r.h) + 4 + 3 * sigma)
        ph, pw = r.photo.shape[:2]
        x0, y0 = max(0, int(r.cx) - half), max(0, int(r.cy) - half)
        window = r.photo[y0 : min(ph, int(r.cy) + half + 1), x0 : min(pw, int(r.cx) + half + 1)]
        return (cv2.GaussianBlur(window, (0, 0), sigma) if sigma > 0 else window), (x0, y0)

    def _alpha(self, cw: int, ch: int, w: float, h: float, c: float, s: float) -> np.ndarray:
        qx = np.arange(cw, dtype=np.float64)[None, :] - (cw - 1) / 2
        qy = np.arange(ch, dtype=np.float64)[:, None] - (ch - 1) / 2
        u2 = np.abs((2 * c / w) * qx + (2 * s / w) * qy)  # |2u / w|, u along the object's width
        v2 = np.abs((2 * c / h) * qy - (2 * s / h) * qx)
        p = int(self.power)
        # rho = (|2u/w|^p + |2v/h|^p)^(1/p) by products and a table root (numpy's float power is SVML on
        # AVX-512); the root is exact only where the edge is soft, |1 - rho| < feather / min(w, h) <= 1/3
        rho = root(ipow(u2, p) + ipow(v2, p), p)
        edge = 0.5 * min(w, h) / self.feather  # (1 - rho) * edge: feathers inside the edge
        rho *= -edge
        rho += edge + 0.5
        return np.minimum(np.maximum(rho, 0.0, out=rho), 1.0, out=rho).astype(np.float32)


def _saturate(bgr: np.ndarray, gain: float) -> np.ndarray:
    """uint8 BGR with its saturation scaled by ``gain`` (HSV to BGR in numpy: OpenCV's depends on the CPU)."""
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    hsv[:, :, 1] = np.clip(hsv[:, :, 1].astype(np.float64) * gain, 0, 255).astype(np.uint8)
    return hsv_to_bgr(hsv)


def draw_mask(rng: np.random.Generator) -> tuple[float, float]:
    """A mask family (superellipse power) and edge softness."""
    return float(rng.choice([2.0, 3.0, 5.0, 10.0])), float(rng.uniform(0.6, 2.0))


def bounding_box(alpha: np.ndarray, x0: int, y0: int) -> tuple[int, int, int, int]:
    """Frame box (x, y, w, h) of the sprite's mask (alpha > 0.5) pasted at top-left (x0, y0)."""
    ys, xs = np.nonzero(alpha > 0.5)
    if len(xs) == 0:
        return x0, y0, 2, 2
    return x0 + int(xs.min()), y0 + int(ys.min()), int(xs.max() - xs.min()) + 1, int(ys.max() - ys.min()) + 1
