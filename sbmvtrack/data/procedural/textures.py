"""Textures for procedural training scenes: dead leaves, octave noise and regions of photographs.

Every pixel is computed with operations whose results do not depend on the CPU's instruction set:
integer drawing (``cv2.circle`` / ``fillConvexPoly`` at integer coordinates), uint8 resizing (OpenCV's
fixed-point path), Python ``math`` on scalars, and elementwise float64 arithmetic (IEEE-exact in any
SIMD width). No float32 OpenCV kernel, no numpy transcendental on arrays and no reduction feeds a
pixel, so a scene is the same bytes on an AVX2, AVX-512 or AMX host.

Dead leaves (Lee, Mumford and Huang, 2001): occluding shapes with radii drawn from a power law
``p(r) ~ r^-3`` give scale-invariant images whose statistics resemble natural ones; the target and
its background are drawn from the same palette, so only the template says which region is the target.
"""

from __future__ import annotations

import math

import cv2
import numpy as np


def scene_palette(rng: np.random.Generator, anchors: int | None = None) -> np.ndarray:
    """(K, 3) int colours of one scene: a few anchor colours, each the centre of a spread of leaf colours."""
    k = int(anchors if anchors is not None else rng.integers(2, 7))
    return rng.integers(0, 256, size=(k, 3))


# Angles come from a table built with Python's math (numpy's array cos / sin dispatch on the instruction
# set); 384 steps hold the vertices of triangles and rectangles exactly (384 is a multiple of 2 * 3 * 4).
ANGLE_STEPS = 384
_COS = np.array([math.cos(2.0 * math.pi * k / ANGLE_STEPS) for k in range(ANGLE_STEPS)])
_SIN = np.array([math.sin(2.0 * math.pi * k / ANGLE_STEPS) for k in range(ANGLE_STEPS)])


def _power_law_radii(rng: np.random.Generator, n: int, r_min: float, r_max: float) -> np.ndarray:
    # inverse CDF of p(r) ~ r^-3 on [r_min, r_max] (sqrt and division are exact IEEE operations)
    inv = 1.0 / (r_min * r_min) - rng.random(n) * (1.0 / (r_min * r_min) - 1.0 / (r_max * r_max))
    return 1.0 / np.sqrt(inv)


def _vertices(cx: np.ndarray, cy: np.ndarray, r: np.ndarray, aspect: np.ndarray, turn: np.ndarray,
              sides: int) -> np.ndarray:
    """(n, sides, 2) int32 vertices of regular polygons stretched by ``aspect`` and turned by ``turn`` steps."""
    k = (np.arange(sides) * (ANGLE_STEPS // sides) + ANGLE_STEPS // (2 * sides))[None, :]
    x = (r * aspect)[:, None] * _COS[k]
    y = (r / aspect)[:, None] * _SIN[k]
    c, s = _COS[turn][:, None], _SIN[turn][:, None]
    px = np.rint(cx[:, None] + x * c - y * s)
    py = np.rint(cy[:, None] + x * s + y * c)
    return np.stack([px, py], axis=-1).astype(np.int32)


def draw_leaves(canvas: np.ndarray, rng: np.random.Generator, cx: np.ndarray, cy: np.ndarray,
                radii: np.ndarray, colours: np.ndarray) -> None:
    """Opaque shapes in order (the last in front): discs, rectangles and triangles of random aspect and angle."""
    n = len(radii)
    kinds = rng.integers(3, size=n)
    aspect = rng.uniform(0.5, 1.0, n)
    aspect = np.where(rng.random(n) < 0.5, aspect, 1.0 / aspect)
    turn = rng.integers(ANGLE_STEPS, size=n)
    quads = _vertices(cx, cy, radii, aspect, turn, 4)
    tris = _vertices(cx, cy, radii, aspect, turn, 3)
    centres = np.rint(np.stack([cx, cy], axis=1)).astype(int)
    discs = np.maximum(1, np.rint(radii)).astype(int)
    for i in range(n):
        colour = tuple(int(v) for v in colours[i])
        if kinds[i] == 0:
            cv2.circle(canvas, (int(centres[i, 0]), int(centres[i, 1])), int(discs[i]), colour, -1, cv2.LINE_8)
        else:
            cv2.fillConvexPoly(canvas, quads[i] if kinds[i] == 1 else tris[i], colour, cv2.LINE_8)


def leaf_colours(palette: np.ndarray, rng: np.random.Generator, n: int, spread: float = 28.0) -> np.ndarray:
    """(n, 3) int colours, each a palette anchor plus Gaussian spread."""
    base = palette[rng.integers(len(palette), size=n)]
    return np.clip(np.rint(base + rng.normal(0.0, spread, (n, 3))), 0, 255).astype(int)


def dead_leaves(h: int, w: int, palette: np.ndarray, rng: np.random.Generator,
                r_min: float = 4.0, r_max: float | None = None, coverage: float = 2.0) -> np.ndarray:
    """An (h, w, 3) uint8 dead-leaves image; ``coverage`` is the summed leaf area over the image area."""
    r_max = r_max if r_max is not None else 0.35 * max(h, w)
    canvas = np.empty((h, w, 3), dtype=np.uint8)
    canvas[:] = leaf_colours(palette, rng, 1)[0]
    # E[r^2] of the truncated power law, so the expected summed area is coverage * h * w
    mean_r2 = 2.0 * math.log(r_max / r_min) / (1.0 / (r_min * r_min) - 1.0 / (r_max * r_max))
    n = min(4000, int(coverage * h * w / (math.pi * mean_r2)) + 1)
    radii = _power_law_radii(rng, n, r_min, r_max)
    cx = rng.random(n) * (w + 2 * radii) - radii
    cy = rng.random(n) * (h + 2 * radii) - radii
    draw_leaves(canvas, rng, cx, cy, radii, leaf_colours(palette, rng, n))
    return canvas


def octave_noise(h: int, w: int, rng: np.random.Generator, octaves: int = 4) -> np.ndarray:
    """(h, w) int16 noise around 0 with energy at several scales (uint8 grids, bilinearly enlarged)."""
    total = np.zeros((h, w), dtype=np.int32)
    for k in range(octaves):
        step = 2 ** (k + 1)
        grid = rng.integers(0, 256, size=(max(2, h // step + 2), max(2, w // step + 2)), dtype=np.uint8)
        up = cv2.resize(grid, (w, h), interpolation=cv2.INTER_LINEAR)  # uint8: fixed-point, ISA-independent
        total += (up.astype(np.int32) - 128) * (k + 1)  # coarser octaves weigh more (a 1/f-like spectrum)
    return (total // (octaves * (octaves + 1) // 2)).astype(np.int16)


def add_grain(image: np.ndarray, rng: np.random.Generator, strength: float) -> np.ndarray:
    """``image`` plus octave noise scaled by ``strength`` (0: unchanged), as uint8."""
    if strength <= 0:
        return image
    noise = octave_noise(image.shape[0], image.shape[1], rng).astype(np.float64) * strength
    out = image.astype(np.float64) + noise[:, :, None]
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def photo_region(photo: np.ndarray, h: int, w: int, rng: np.random.Generator,
                 zoom_range: tuple[float, float] = (0.4, 1.6)) -> np.ndarray:
    """An (h, w, 3) uint8 region of ``photo`` at a random zoom, flip and quarter turn."""
    ph, pw = photo.shape[:2]
    zoom = math.exp(float(rng.uniform(math.log(zoom_range[0]), math.log(zoom_range[1]))))
    sh, sw = min(ph, max(4, round(h / zoom))), min(pw, max(4, round(w / zoom)))
    y0, x0 = int(rng.integers(0, ph - sh + 1)), int(rng.integers(0, pw - sw + 1))
    region = photo[y0:y0 + sh, x0:x0 + sw]
    if rng.random() < 0.5:
        region = region[:, ::-1]
    if rng.random() < 0.5:
        region = region[::-1]
    region = np.ascontiguousarray(region)
    # uint8 resizing is fixed-point in OpenCV (the same bytes at every dispatch level)
    return cv2.resize(region, (w, h), interpolation=cv2.INTER_AREA if zoom < 1 else cv2.INTER_LINEAR)
