"""Compositing a frame: pasting sprites, planning the occluders, illumination.

A sprite is pasted at its drawn box; :class:`Placed` keeps where it landed, which the ground truth
(:mod:`.truth`) reads to measure how much of the target is visible.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from .appearance import Sprite, make_canopy
from .motion import Style, smooth_noise


@dataclass
class Placed:
    """Where a pasted sprite landed: its full alpha and the frame / sprite windows of the overlap."""

    alpha: np.ndarray
    frame_win: tuple[int, int, int, int] | None  # x0, y0, x1, y1 in the frame
    sprite_xy: tuple[int, int] = (0, 0)  # top-left of the overlap inside the sprite


def _window(x0: int, y0: int, w: int, h: int, size: tuple[int, int]) -> tuple[tuple[int, int, int, int] | None,
                                                                              tuple[int, int]]:
    fx0, fy0 = max(0, x0), max(0, y0)
    fx1, fy1 = min(size[0], x0 + w), min(size[1], y0 + h)
    if fx1 <= fx0 or fy1 <= fy0:
        return None, (0, 0)
    return (fx0, fy0, fx1, fy1), (fx0 - x0, fy0 - y0)


def paste(frame: np.ndarray, bgr: np.ndarray, alpha: np.ndarray, x0: int, y0: int) -> Placed:
    """Alpha-blend a sprite (already at its drawn size) into ``frame`` at top-left (x0, y0)."""
    h, w = alpha.shape
    win, (sx, sy) = _window(x0, y0, w, h, (frame.shape[1], frame.shape[0]))
    if win is None:
        return Placed(alpha, None)
    fx0, fy0, fx1, fy1 = win
    a = alpha[sy : sy + fy1 - fy0, sx : sx + fx1 - fx0]
    a = cv2.merge([a] * frame.shape[2])  # one weight per channel: a broadcast over the last axis of 3 is slow
    blended = frame[fy0:fy1, fx0:fx1].astype(np.float32)
    blended *= 1 - a
    a *= bgr[sy : sy + fy1 - fy0, sx : sx + fx1 - fx0]
    blended += a
    blended += 0.5
    frame[fy0:fy1, fx0:fx1] = np.clip(blended, 0, 255).astype(np.uint8)
    return Placed(alpha, win, (sx, sy))


def drawn_box(centre: np.ndarray, wh: np.ndarray) -> tuple[int, int, int, int]:
    w, h = max(2, int(round(wh[0]))), max(2, int(round(wh[1])))
    return int(round(centre[0] - w / 2)), int(round(centre[1] - h / 2)), w, h


def paste_sprite(frame: np.ndarray, sprite: Sprite, centre: np.ndarray, wh: np.ndarray) -> Placed:
    x0, y0, w, h = drawn_box(centre, wh)
    bgr = cv2.resize(sprite.bgr, (w, h), interpolation=cv2.INTER_AREA)
    alpha = cv2.resize(sprite.alpha, (w, h), interpolation=cv2.INTER_AREA)
    return paste(frame, bgr, alpha, x0, y0)


@dataclass
class Occluder:
    x: int  # top-left in ground coordinates
    y: int
    sprite: Sprite


SpriteMaker = Callable[[np.random.Generator, int], Sprite]  # (rng, radius) -> an occluder's sprite


def plan_occluders(rng: np.random.Generator, style: Style, centres: np.ndarray, wh: np.ndarray,
                   cam: np.ndarray, ground_size: tuple[int, int], clean: int,
                   make_sprite: SpriteMaker = make_canopy) -> list[Occluder]:
    """Occluders (by default tree canopies) put on the target's path (partial or full occlusion) plus
    incidental ones elsewhere."""
    n = len(centres)
    early = centres[: clean + 1] + cam[: clean + 1]
    clear = float(wh[: clean + 1].max()) + 4

    def off_start(c: np.ndarray, radius: float) -> bool:  # never on the target's first frames
        d = early - c
        return bool(np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]).min() > radius + clear)  # no library norm

    placed = []
    for _ in range(style.occlusions):
        t = int(rng.integers(clean, max(clean + 1, n - 5)))
        side = float(wh[t].max())
        if rng.random() < 0.5:  # full occlusion: a canopy larger than the target, centred on its path
            radius, offset = side * rng.uniform(0.8, 1.15), np.zeros(2)
        else:
            radius = side * rng.uniform(0.45, 0.7)
            angle = rng.uniform(0, 2 * math.pi)
            offset = side * rng.uniform(0.45, 0.8) * np.array([math.cos(angle), math.sin(angle)])
        centre = centres[t] + cam[t] + offset
        if off_start(centre, radius):
            placed.append(_occluder_at(rng, centre, int(max(4, radius)), make_sprite))
    for _ in range(int(rng.integers(2, 8))):
        radius = int(rng.integers(8, 26))
        c = rng.random(2) * np.asarray(ground_size, dtype=np.float64)
        if off_start(c, radius):
            placed.append(_occluder_at(rng, c, radius, make_sprite))
    return placed


def _occluder_at(rng: np.random.Generator, centre: np.ndarray, radius: int, make_sprite: SpriteMaker) -> Occluder:
    sprite = make_sprite(rng, radius)
    half_h, half_w = sprite.alpha.shape[0] // 2, sprite.alpha.shape[1] // 2
    return Occluder(int(round(centre[0])) - half_w, int(round(centre[1])) - half_h, sprite)


def occlusion_alpha(occluders: list[Occluder], cam: np.ndarray, win: tuple[int, int, int, int]) -> np.ndarray:
    """Union (max) of the occluders' alpha over the frame window ``win``."""
    fx0, fy0, fx1, fy1 = win
    out = np.zeros((fy1 - fy0, fx1 - fx0), np.float32)
    for occ in occluders:
        h, w = occ.sprite.alpha.shape
        ox, oy = occ.x - int(cam[0]) - fx0, occ.y - int(cam[1]) - fy0
        sub, (sx, sy) = _window(ox, oy, w, h, (out.shape[1], out.shape[0]))
        if sub is None:
            continue
        x0, y0, x1, y1 = sub
        np.maximum(out[y0:y1, x0:x1], occ.sprite.alpha[sy : sy + y1 - y0, sx : sx + x1 - x0], out=out[y0:y1, x0:x1])
    return out


Gain = Callable[[int], "float | np.ndarray"]


def illumination(rng: np.random.Generator, n: int, size: tuple[int, int], varying: bool) -> Gain:
    """A function t -> the gain of frame t: a scalar, or a per-pixel (h, w, 3) map under varying light."""
    w, h = size
    if not varying:
        gains = 1.0 + 0.03 * smooth_noise(rng, n, 20.0)
        return lambda t: float(gains[t])
    gains = np.clip(1.0 + 0.25 * smooth_noise(rng, n, 30.0), 0.55, 1.4)
    phase = rng.uniform(0, 2 * math.pi) + 0.02 * np.arange(n)
    # A tilted plane: g (1 + 0.3 (cos(phase) x + sin(phase) y)) over [-1, 1]^2, held at its value on the border
    # pixels' centres of a 16 x 12 grid, as the bilinear upsampling of that grid gave (computed directly: the
    # float resize went through IPP, whose rounding depends on the CPU).
    xx, yy = _grid_coordinates(w, 16), _grid_coordinates(h, 12)

    def gain_map(t: int) -> np.ndarray:  # (h, w, 3): one gain per channel, so that no product broadcasts
        g = float(gains[t])
        across = np.repeat(((g * 0.3 * math.cos(phase[t])) * xx).astype(np.float32), 3)
        down = (g + (g * 0.3 * math.sin(phase[t])) * yy).astype(np.float32)
        return (down[:, None] + across[None, :]).reshape(h, w, 3)

    return gain_map


def _grid_coordinates(size: int, cells: int) -> np.ndarray:
    """Where each of ``size`` pixels falls on ``cells`` grid points spanning [-1, 1] (pixel centres aligned,
    clamped to the end points)."""
    pos = np.clip((np.arange(size) + 0.5) * (cells / size) - 0.5, 0, cells - 1)
    return -1.0 + pos * (2.0 / (cells - 1))


def apply_gain(frame: np.ndarray, gain: float | np.ndarray) -> np.ndarray:
    """``frame`` times a scalar gain (rounded, through a table) or a per-pixel map (truncated)."""
    if isinstance(gain, float):
        levels = np.arange(256, dtype=np.float32) * np.float32(gain)
        return cv2.LUT(frame, np.clip(np.floor(levels + np.float32(0.5)), 0, 255).astype(np.uint8))
    lit = frame.astype(np.float32)
    lit *= gain
    return np.clip(lit, 0, 255, out=lit).astype(np.uint8)
