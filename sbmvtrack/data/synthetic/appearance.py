"""Appearance of the synthetic scenes: aerial-like ground, target and distractor sprites, tree canopies."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .portable import gaussian_blur, hsv_to_bgr, resize_cubic

# BGR ground colours (grass, crops, soil, sand, asphalt, concrete), pulled towards grey: an aerial
# view is hazy and desaturated, which keeps the saturated targets distinct.
_PALETTE = np.array([[70, 110, 80], [60, 95, 70], [80, 120, 110], [75, 100, 125], [110, 140, 160],
                     [100, 105, 105], [130, 130, 128], [55, 75, 60], [95, 125, 140]], dtype=np.float32)
_GROUND = 0.6 * _PALETTE + 0.4 * ((_PALETTE[:, 0] + _PALETTE[:, 1] + _PALETTE[:, 2]) / 3)[:, None]


def make_ground(rng: np.random.Generator, h: int, w: int, clutter: bool) -> np.ndarray:
    """Aerial-like ground: field patches, mid-frequency texture, roads, roofs, grain (BGR uint8)."""
    cell = int(rng.integers(40, 90))
    gh, gw = h // cell + 2, w // cell + 2
    coarse = _GROUND[rng.integers(len(_GROUND), size=(gh, gw))] + rng.normal(0, 8, (gh, gw, 3))
    # Blurred in uint8, whose Gaussian blur is bit-exact on every CPU (the float one is not); the cells are
    # flat, so rounding them first loses nothing that the grain added below does not cover.
    cells = np.clip(np.floor(coarse + 0.5), 0, 255).astype(np.uint8)
    ground = cv2.GaussianBlur(cv2.resize(cells, (w, h), interpolation=cv2.INTER_NEAREST), (0, 0), 2.0)
    ground = ground.astype(np.float32)
    ground += resize_cubic(rng.normal(0, 11, (h // 8 + 1, w // 8 + 1)), (w, h))[:, :, None]
    _draw_roads(rng, ground)
    _draw_roofs(rng, ground)
    if clutter:
        _draw_parked(rng, ground)
    ground += rng.normal(0, 2.5, (h, w, 1)).astype(np.float32)
    return np.clip(ground, 0, 255).astype(np.uint8)


def _draw_roads(rng: np.random.Generator, img: np.ndarray) -> None:
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(1, 5))):
        grey = float(rng.uniform(95, 150))
        width = int(rng.integers(6, 16))
        p1 = (int(rng.integers(0, w)), 0) if rng.random() < 0.5 else (0, int(rng.integers(0, h)))
        p2 = (int(rng.integers(0, w)), h - 1) if p1[1] == 0 else (w - 1, int(rng.integers(0, h)))
        cv2.line(img, p1, p2, (grey, grey, grey + 3), width, cv2.LINE_AA)
        cv2.line(img, p1, p2, (grey + 60,) * 3, 1, cv2.LINE_AA)


def _draw_roofs(rng: np.random.Generator, img: np.ndarray) -> None:
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(h * w // 60000 + 2, h * w // 20000 + 4))):
        bw, bh = int(rng.integers(20, 80)), int(rng.integers(20, 80))
        x, y = int(rng.integers(0, max(1, w - bw))), int(rng.integers(0, max(1, h - bh)))
        tone = float(rng.uniform(80, 190))
        colour = (tone, tone * rng.uniform(0.9, 1.05), tone * rng.uniform(0.95, 1.15))
        cv2.rectangle(img, (x + 4, y + 4), (x + bw + 4, y + bh + 4), (35, 40, 40), -1)  # shadow
        cv2.rectangle(img, (x, y), (x + bw, y + bh), colour, -1)
        cv2.line(img, (x, y + bh // 2), (x + bw, y + bh // 2), (tone * 0.7,) * 3, 1)


def _draw_parked(rng: np.random.Generator, img: np.ndarray) -> None:
    """Static car-sized blobs in muted colours: background clutter near the target's size."""
    h, w = img.shape[:2]
    for _ in range(int(rng.integers(15, 40))):
        bw, bh = int(rng.integers(8, 30)), int(rng.integers(6, 20))
        x, y = int(rng.integers(0, w - bw)), int(rng.integers(0, h - bh))
        hsv = np.uint8([rng.integers(0, 180), rng.integers(40, 110), rng.integers(90, 200)])
        colour = hsv_to_bgr(hsv).astype(float).tolist()
        cv2.rectangle(img, (x, y), (x + bw, y + bh), colour, -1)


@dataclass
class Sprite:
    bgr: np.ndarray  # (S, S, 3) float32
    alpha: np.ndarray  # (S, S) float32 in [0, 1]


@dataclass
class Look:
    """Parameters of a target sprite; a distractor is the same look with a shifted hue."""

    hue: float
    hue2: float
    pattern: str
    period: float
    angle: float
    shape: str


SPRITE = 64


def draw_look(rng: np.random.Generator) -> Look:
    hue = float(rng.uniform(0, 180))
    return Look(hue=hue, hue2=(hue + rng.uniform(50, 130)) % 180,
                pattern=str(rng.choice(["stripes", "checker", "spots", "body"])),
                period=float(rng.uniform(10, 20)), angle=float(rng.uniform(0, math.pi)),
                shape=str(rng.choice(["ellipse", "rect", "diamond"])))


def similar_look(rng: np.random.Generator, look: Look) -> Look:
    """Same shape and pattern, hue shifted by 25-60 degrees (OpenCV hue units are 2 degrees)."""
    shift = float(rng.uniform(12, 30)) * (1 if rng.random() < 0.5 else -1)
    return Look(hue=(look.hue + shift) % 180, hue2=(look.hue2 + shift) % 180, pattern=look.pattern,
                period=look.period * float(rng.uniform(0.8, 1.25)), angle=look.angle, shape=look.shape)


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return hsv_to_bgr(np.uint8([h, s, v])).astype(np.float32)


def _pattern(look: Look, rng: np.random.Generator) -> np.ndarray:
    yy, xx = np.mgrid[0:SPRITE, 0:SPRITE].astype(np.float32)
    u = xx * math.cos(look.angle) + yy * math.sin(look.angle)
    if look.pattern == "stripes":  # sin(2 pi u / period) > 0, from the phase alone (no array sin)
        phase = u / look.period
        phase = phase - np.floor(phase)
        return ((phase > 0) & (phase < 0.5)).astype(np.float32)
    if look.pattern == "checker":
        v = -xx * math.sin(look.angle) + yy * math.cos(look.angle)
        return ((np.floor(u / look.period) + np.floor(v / look.period)) % 2).astype(np.float32)
    if look.pattern == "spots":
        m = np.zeros((SPRITE, SPRITE), np.float32)
        for _ in range(6):
            c = tuple(int(v) for v in rng.integers(8, SPRITE - 8, size=2))
            cv2.circle(m, c, int(look.period * 0.45), 1.0, -1)
        return m
    m = np.zeros((SPRITE, SPRITE), np.float32)  # "body": a vehicle-like cabin block and a stripe
    cv2.rectangle(m, (18, 12), (46, 28), 1.0, -1)
    cv2.rectangle(m, (28, 30), (36, 60), 1.0, -1)
    return m


def _shape_mask(shape: str) -> np.ndarray:
    m = np.zeros((SPRITE, SPRITE), np.float32)
    c, r = SPRITE // 2, SPRITE // 2 - 2
    if shape == "ellipse":
        cv2.ellipse(m, (c, c), (r, r), 0, 0, 360, 1.0, -1, cv2.LINE_AA)
    elif shape == "rect":
        cv2.rectangle(m, (3, 3), (SPRITE - 4, SPRITE - 4), 1.0, -1)
    else:
        pts = np.array([[c, 2], [SPRITE - 3, c], [c, SPRITE - 3], [2, c]], np.int32)
        cv2.fillConvexPoly(m, pts, 1.0, cv2.LINE_AA)
    return m


def make_sprite(look: Look, rng: np.random.Generator) -> Sprite:
    """A textured, outlined sprite: two saturated colours in a bold pattern."""
    pattern = _pattern(look, rng)[:, :, None]
    c1, c2 = _hsv(look.hue, 230, 235), _hsv(look.hue2, 200, 120)
    bgr = c1 * (1 - pattern) + c2 * pattern
    alpha = _shape_mask(look.shape)
    inner = cv2.erode(alpha, np.ones((5, 5), np.uint8))
    bgr = bgr * (0.35 + 0.65 * inner[:, :, None])  # dark outline against the ground
    return Sprite(bgr.astype(np.float32), alpha)


def make_canopy(rng: np.random.Generator, radius: int) -> Sprite:
    """A tree canopy (textured dark green blob with a lumpy, soft edge) used as an occluder."""
    size = 2 * radius + 5
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64) - size // 2
    lumps = 1 + 0.12 * _sin_harmonic(xx, yy, 5, rng.uniform(0, 6)) + 0.08 * _sin_harmonic(xx, yy, 9, rng.uniform(0, 6))
    dist = np.sqrt(xx * xx + yy * yy) / (radius * lumps)
    alpha = np.clip((1.0 - dist) * radius / 2.0, 0, 1).astype(np.float32)
    tone = gaussian_blur(rng.normal(0, 12, (size, size)).astype(np.float32), 1.5).astype(np.float32)[:, :, None]
    base = np.array([40, 85, 45], np.float32) * (1.1 - 0.4 * dist[:, :, None].clip(0, 1))
    return Sprite(np.clip(base + tone, 0, 255).astype(np.float32), alpha)


def _sin_harmonic(x: np.ndarray, y: np.ndarray, k: int, phase: float) -> np.ndarray:
    """sin(k theta + phase) with theta the angle of (x, y) (0 at the origin): (cos theta + i sin theta)**k by
    repeated products, no array arctan2 or sin (both are SIMD-dispatched, SVML on AVX-512)."""
    r = np.sqrt(x * x + y * y)
    safe = np.where(r > 0, r, 1.0)
    c1, s1 = np.where(r > 0, x / safe, 1.0), y / safe
    c, s = c1, s1
    for _ in range(k - 1):
        c, s = c * c1 - s * s1, s * c1 + c * s1
    return s * math.cos(phase) + c * math.sin(phase)
