"""Procedurally generated UAV-like tracking benchmark (the project's embedded default data).

``sbmvtrack data synth OUT [--train N] [--test M] [--seed S] [--frames F]`` writes::

    OUT/synthetic.json                       what was generated (seed, counts, frame sizes)
    OUT/train/                               GOT-10k layout: dataset 'synthetic_train' (or 'got10k',
        list.txt                               root OUT, split 'train')
        GOT-10k_Train_000001/
            00000001.jpg ...                   JPEG frames
            groundtruth.txt                    x,y,w,h per frame (NaN,NaN,NaN,NaN when absent)
            absence.label  cover.label         1 = absent; visible fraction in eighths (0..8)
            cut_by_image.label  meta_info.ini
    OUT/test/                                UAV123 layout: dataset 'synthetic', root OUT/test
        data_seq/UAV123/synth_001/000001.jpg ...
        anno/UAV123/synth_001.txt              x,y,w,h per frame, NaN,NaN,NaN,NaN where absent
        anno/UAV123/att/synth_001.txt          the 12 UAV123 attribute flags (SV,ARC,LR,FM,FOC,POC,
                                               OV,BC,IV,VC,CM,SOB), computed from the sequence
    OUT/val/                                 (with n_val > 0) the same layout as test/, other sequences

Content: 320x240 to 640x360 frames of an aerial-like textured ground (fields, roads, roofs, trees)
seen by a panning camera; a small textured target (8-60 px, saturated colours and bold patterns,
clearly unlike the desaturated ground) moves smoothly across the frame with changes of scale and
aspect. Some sequences add similar-looking distractors (same pattern, shifted hue), tree canopies
that occlude the target partially or fully, out-of-view excursions, illumination changes and
parked-car clutter. A frame is absent (NaN row / absence 1) when under 15 % of the target is
visible (inside the image and not occluded). Output is a deterministic function of the seed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sbmvtrack.config import write_text_atomic

DEFAULT_TRAIN = 40
DEFAULT_TEST = 8
TRAIN_FRAMES = 100
DEFAULT_TEST_FRAMES = 250
FRAME_SIZES = [(320, 240), (400, 300), (480, 270), (480, 360), (512, 288), (640, 360)]  # (w, h)
JPEG_QUALITY = 82
MIN_SIDE, MAX_SIDE = 8.0, 60.0
MANIFEST = "synthetic.json"
VISIBLE_MIN = 0.15  # a target with less of itself visible is absent
# Each split renders from its own random stream (numpy SeedSequence spawn key [seed, stream, index]), so
# train, val and test never share a sequence; the test stream is the one the benchmark always had.
SPLIT_STREAMS = {"train": 0, "test": 1, "val": 2}
EVAL_SPLITS = ("val", "test")  # UAV123 layout, evaluated with the test split's generator settings
UAV123_ATTRIBUTES = ["SV", "ARC", "LR", "FM", "FOC", "POC", "OV", "BC", "IV", "VC", "CM", "SOB"]

# BGR ground colours (grass, crops, soil, sand, asphalt, concrete), pulled towards grey: an aerial
# view is hazy and desaturated, which keeps the saturated targets distinct.
_PALETTE = np.array([[70, 110, 80], [60, 95, 70], [80, 120, 110], [75, 100, 125], [110, 140, 160],
                     [100, 105, 105], [130, 130, 128], [55, 75, 60], [95, 125, 140]], dtype=np.float32)
_GROUND = 0.6 * _PALETTE + 0.4 * _PALETTE.mean(axis=1, keepdims=True)


# ----------------------------------------------------------------------------------------------
# Random smooth signals
# ----------------------------------------------------------------------------------------------


def smooth_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """Unit-variance Gaussian-filtered white noise of length n (correlation length ~sigma frames)."""
    half = int(3 * sigma) + 1
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    raw = rng.standard_normal(n + 2 * half)
    out = np.convolve(raw, kernel / kernel.sum(), mode="valid")[:n]
    return (out - out.mean()) / (out.std() + 1e-9)


# ----------------------------------------------------------------------------------------------
# Appearance: ground, sprites (targets, distractors), occluders
# ----------------------------------------------------------------------------------------------


def make_ground(rng: np.random.Generator, h: int, w: int, clutter: bool) -> np.ndarray:
    """Aerial-like ground: field patches, mid-frequency texture, roads, roofs, grain (BGR uint8)."""
    cell = int(rng.integers(40, 90))
    gh, gw = h // cell + 2, w // cell + 2
    coarse = _GROUND[rng.integers(len(_GROUND), size=(gh, gw))] + rng.normal(0, 8, (gh, gw, 3))
    ground = cv2.resize(coarse.astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    ground = cv2.GaussianBlur(ground, (0, 0), 2.0)
    mid = cv2.resize(rng.normal(0, 11, (h // 8 + 1, w // 8 + 1)).astype(np.float32), (w, h),
                     interpolation=cv2.INTER_CUBIC)
    ground += mid[:, :, None]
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
        hsv = np.uint8([[[rng.integers(0, 180), rng.integers(40, 110), rng.integers(90, 200)]]])
        colour = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0].astype(float).tolist()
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
    return cv2.cvtColor(np.uint8([[[h, s, v]]]), cv2.COLOR_HSV2BGR)[0, 0].astype(np.float32)


def _pattern(look: Look, rng: np.random.Generator) -> np.ndarray:
    yy, xx = np.mgrid[0:SPRITE, 0:SPRITE].astype(np.float32)
    u = xx * math.cos(look.angle) + yy * math.sin(look.angle)
    if look.pattern == "stripes":
        return (np.sin(2 * math.pi * u / look.period) > 0).astype(np.float32)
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
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) - size // 2
    angle = np.arctan2(yy, xx)
    lumps = 1 + 0.12 * np.sin(5 * angle + rng.uniform(0, 6)) + 0.08 * np.sin(9 * angle + rng.uniform(0, 6))
    dist = np.sqrt(xx**2 + yy**2) / (radius * lumps)
    alpha = np.clip((1.0 - dist) * radius / 2.0, 0, 1).astype(np.float32)
    tone = rng.normal(0, 12, (size, size)).astype(np.float32)
    tone = cv2.GaussianBlur(tone, (0, 0), 1.5)[:, :, None]
    base = np.array([40, 85, 45], np.float32) * (1.1 - 0.4 * dist[:, :, None].clip(0, 1))
    return Sprite(np.clip(base + tone, 0, 255), alpha)


# ----------------------------------------------------------------------------------------------
# Motion
# ----------------------------------------------------------------------------------------------


@dataclass
class Style:
    out_of_view: bool
    occlusions: int
    distractors: int
    illumination: bool
    clutter: bool
    fast: bool
    camera_speed: float


def draw_style(rng: np.random.Generator) -> Style:
    return Style(out_of_view=rng.random() < 0.35,
                 occlusions=int(rng.integers(1, 4)) if rng.random() < 0.55 else 0,
                 distractors=int(rng.integers(1, 4)) if rng.random() < 0.6 else 0,
                 illumination=rng.random() < 0.4, clutter=rng.random() < 0.4, fast=rng.random() < 0.25,
                 camera_speed=float(rng.uniform(0.3, 3.0)))


def camera_path(rng: np.random.Generator, n: int, speed: float, pad: int) -> np.ndarray:
    """(n, 2) integer top-left of the view in the ground image; smooth, within [0, pad]."""
    vel = np.stack([smooth_noise(rng, n, 15.0), smooth_noise(rng, n, 15.0)], 1) * speed
    path = np.cumsum(vel, axis=0)
    path -= path.min(axis=0)
    span = path.max(axis=0)
    scale = np.where(span > pad, pad / np.maximum(span, 1e-9), 1.0)
    path = path * scale + (pad - span * scale) * rng.random(2)
    return np.round(path).astype(np.int64)


def target_sizes(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2) w, h: a log-uniform base size with smooth scale and aspect changes."""
    s0 = math.exp(rng.uniform(math.log(12), math.log(42)))
    a0 = math.exp(rng.uniform(math.log(0.5), math.log(2.0)))
    s = s0 * np.exp(0.3 * smooth_noise(rng, n, 25.0))
    a = a0 * np.exp(0.2 * smooth_noise(rng, n, 30.0))
    wh = np.stack([s * np.sqrt(a), s / np.sqrt(a)], 1)
    return np.clip(wh, MIN_SIDE, MAX_SIDE)


def _fully_outside(c: np.ndarray, wh: np.ndarray, size: tuple[int, int]) -> bool:
    return bool(c[0] + wh[0] / 2 < 0 or c[0] - wh[0] / 2 > size[0] or c[1] + wh[1] / 2 < 0
                or c[1] - wh[1] / 2 > size[1])


def _inside(c: np.ndarray, wh: np.ndarray, size: tuple[int, int], margin: float) -> bool:
    return bool(np.all(c - wh / 2 >= margin) and np.all(c + wh / 2 <= np.asarray(size) - margin))


def _speeds(rng: np.random.Generator, n: int, base: float, fast: bool, clean: int) -> np.ndarray:
    speed = base * np.exp(0.3 * smooth_noise(rng, n, 20.0))
    if fast:  # one burst of 3x speed
        t0 = int(rng.integers(clean, max(clean + 1, n - 20)))
        speed[t0 : t0 + int(rng.integers(8, 20))] *= 3.0
    return speed


def move(rng: np.random.Generator, n: int, size: tuple[int, int], wh: np.ndarray, style: Style | None,
         clean: int) -> np.ndarray:
    """(n, 2) centres of a smoothly moving object in frame coordinates (bounces off the borders).

    With ``style.out_of_view`` the object leaves the frame once after ``clean`` frames, stays out
    for a while and comes back.
    """
    w, h = size
    c = np.array([rng.uniform(0.25, 0.75) * w, rng.uniform(0.25, 0.75) * h])
    heading = rng.uniform(0, 2 * math.pi)
    turn = 0.05 * smooth_noise(rng, n, 12.0)
    base = float(np.clip(rng.uniform(0.08, 0.2) * wh[0].mean(), 1.2, 4.5))
    speed = _speeds(rng, n, base, bool(style and style.fast), clean)
    t_exit = int(rng.integers(clean, max(clean + 1, n // 2))) if style and style.out_of_view else -1
    mode, stay = "normal", 0
    out = np.zeros((n, 2))
    for t in range(n):
        out[t] = c
        if t == t_exit:
            mode, heading = "exit", _nearest_border_heading(c, size)
        if mode == "exit" and _fully_outside(c, wh[t], size):
            mode, stay = "away", int(rng.integers(5, 25))
        elif mode == "away":
            stay -= 1
            if stay <= 0:
                mode, heading = "return", heading + math.pi
        elif mode == "return" and _inside(c, wh[t], size, 4.0):
            mode = "normal"
        if mode == "normal":
            heading += turn[t]
            heading = _bounce(c, wh[t], heading, size)
        pace = speed[t] * (1.0 if mode == "normal" else 2.0)  # excursions are brisk, so they end in time
        c = c + pace * np.array([math.cos(heading), math.sin(heading)])
    return out


def _nearest_border_heading(c: np.ndarray, size: tuple[int, int]) -> float:
    gaps = [c[0], size[0] - c[0], c[1], size[1] - c[1]]
    return [math.pi, 0.0, -math.pi / 2, math.pi / 2][int(np.argmin(gaps))]


def _bounce(c: np.ndarray, wh: np.ndarray, heading: float, size: tuple[int, int]) -> float:
    vx, vy = math.cos(heading), math.sin(heading)
    margin = 4.0
    if (c[0] - wh[0] / 2 < margin and vx < 0) or (c[0] + wh[0] / 2 > size[0] - margin and vx > 0):
        vx = -vx
    if (c[1] - wh[1] / 2 < margin and vy < 0) or (c[1] + wh[1] / 2 > size[1] - margin and vy > 0):
        vy = -vy
    return math.atan2(vy, vx)


# ----------------------------------------------------------------------------------------------
# Rendering
# ----------------------------------------------------------------------------------------------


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
    a = alpha[sy : sy + fy1 - fy0, sx : sx + fx1 - fx0, None]
    roi = frame[fy0:fy1, fx0:fx1].astype(np.float32)
    blended = roi * (1 - a) + bgr[sy : sy + fy1 - fy0, sx : sx + fx1 - fx0] * a
    frame[fy0:fy1, fx0:fx1] = np.clip(blended + 0.5, 0, 255).astype(np.uint8)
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


def plan_occluders(rng: np.random.Generator, style: Style, centres: np.ndarray, wh: np.ndarray,
                   cam: np.ndarray, ground_size: tuple[int, int], clean: int) -> list[Occluder]:
    """Canopies put on the target's path (partial or full occlusion) plus incidental trees."""
    n = len(centres)
    early = centres[: clean + 1] + cam[: clean + 1]
    clear = float(wh[: clean + 1].max()) + 4

    def off_start(c: np.ndarray, radius: float) -> bool:  # never on the target's first frames
        return bool(np.min(np.linalg.norm(early - c, axis=1)) > radius + clear)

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
            placed.append(_occluder_at(rng, centre, int(max(4, radius))))
    for _ in range(int(rng.integers(2, 8))):
        radius = int(rng.integers(8, 26))
        c = rng.random(2) * np.asarray(ground_size, dtype=np.float64)
        if off_start(c, radius):
            placed.append(_occluder_at(rng, c, radius))
    return placed


def _occluder_at(rng: np.random.Generator, centre: np.ndarray, radius: int) -> Occluder:
    sprite = make_canopy(rng, radius)
    half = sprite.alpha.shape[0] // 2
    return Occluder(int(round(centre[0])) - half, int(round(centre[1])) - half, sprite)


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
    """A function t -> the gain of frame t: a scalar, or a per-pixel map under varying light."""
    w, h = size
    if not varying:
        gains = 1.0 + 0.03 * smooth_noise(rng, n, 20.0)
        return lambda t: float(gains[t])
    gains = np.clip(1.0 + 0.25 * smooth_noise(rng, n, 30.0), 0.55, 1.4)
    phase = rng.uniform(0, 2 * math.pi) + 0.02 * np.arange(n)
    yy, xx = np.mgrid[-1:1:complex(0, 12), -1:1:complex(0, 16)].astype(np.float32)

    def gain_map(t: int) -> np.ndarray:
        small = gains[t] * (1 + 0.3 * (math.cos(phase[t]) * xx + math.sin(phase[t]) * yy))
        return cv2.resize(small.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)

    return gain_map


def apply_gain(frame: np.ndarray, gain: float | np.ndarray) -> np.ndarray:
    if isinstance(gain, float):
        return cv2.convertScaleAbs(frame, alpha=gain)
    return np.clip(frame.astype(np.float32) * gain[:, :, None], 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------------------------
# One sequence
# ----------------------------------------------------------------------------------------------


@dataclass
class SequenceTask:
    split: str  # 'train' | 'val' | 'test'
    index: int
    seed: int
    frames: int
    frame_paths: list[str]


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


def render_sequence(task: SequenceTask) -> dict:
    """Render one sequence's frames to ``task.frame_paths``; return its ground truth and flags."""
    rng = np.random.default_rng([task.seed, SPLIT_STREAMS[task.split], task.index])
    n = task.frames
    size = tuple(int(v) for v in FRAME_SIZES[int(rng.integers(len(FRAME_SIZES)))])
    style = draw_style(rng)
    clean = min(10, n // 5) if task.split == "train" else min(30, n // 4)
    pad = int(min(600, style.camera_speed * n * 0.4)) + 8
    ground = make_ground(rng, size[1] + pad, size[0] + pad, style.clutter)
    cam = camera_path(rng, n, style.camera_speed, pad)
    look = draw_look(rng)
    sprite = make_sprite(look, rng)
    wh = target_sizes(rng, n)
    centres = move(rng, n, size, wh, style, clean)
    others = []
    for _ in range(style.distractors):
        dwh = np.clip(wh * rng.uniform(0.8, 1.25), MIN_SIDE, MAX_SIDE)
        others.append((make_sprite(similar_look(rng, look), rng), dwh, move(rng, n, size, dwh, None, clean)))
    occluders = plan_occluders(rng, style, centres, wh, cam, (size[0] + pad, size[1] + pad), clean)
    gain = illumination(rng, n, size, style.illumination)
    truth = Truth(np.zeros((n, 4)), np.full((n, 4), np.nan), np.zeros(n), np.zeros(n), np.ones(n))
    for t in range(n):
        frame = ground[cam[t, 1] : cam[t, 1] + size[1], cam[t, 0] : cam[t, 0] + size[0]].copy()
        for dsprite, dwh, dcentres in others:
            paste_sprite(frame, dsprite, dcentres[t], dwh[t])
        placed = paste_sprite(frame, sprite, centres[t], wh[t])
        for occ in occluders:
            paste(frame, occ.sprite.bgr, occ.sprite.alpha, occ.x - int(cam[t, 0]), occ.y - int(cam[t, 1]))
        frame = apply_gain(frame, gain(t))
        cv2.imwrite(task.frame_paths[t], frame, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        _record(truth, t, placed, occluders, cam[t], drawn_box(centres[t], wh[t]), size)
    return {"size": size, "truth": truth, "attributes": attributes(truth, style, cam)}


def _record(truth: Truth, t: int, placed: Placed, occluders: list[Occluder], cam: np.ndarray,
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
    step = np.linalg.norm(np.diff(centres, axis=0), axis=1)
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


# ----------------------------------------------------------------------------------------------
# Writing the two layouts
# ----------------------------------------------------------------------------------------------


def _box_lines(boxes: np.ndarray, fmt: str) -> str:
    lines = ["NaN,NaN,NaN,NaN" if not np.isfinite(b).all() else ",".join(fmt % v for v in b) for b in boxes]
    return "\n".join(lines) + "\n"


def test_name(index: int) -> str:
    return f"synth_{index + 1:03d}"


def train_name(index: int) -> str:
    return f"GOT-10k_Train_{index + 1:06d}"


def _make_task(out: Path, split: str, index: int, seed: int, frames: int) -> SequenceTask:
    if split in EVAL_SPLITS:
        folder = out / split / "data_seq" / "UAV123" / test_name(index)
        paths = [str(folder / f"{k + 1:06d}.jpg") for k in range(frames)]
    else:
        folder = out / "train" / train_name(index)
        paths = [str(folder / f"{k + 1:08d}.jpg") for k in range(frames)]
    folder.mkdir(parents=True, exist_ok=True)
    return SequenceTask(split, index, seed, frames, paths)


def write_test_annotations(out: Path, split: str, index: int, result: dict) -> None:
    anno = out / split / "anno" / "UAV123"
    name = test_name(index)
    write_text_atomic(anno / f"{name}.txt", _box_lines(result["truth"].box, "%d"))
    flags = ",".join(str(int(result["attributes"][k])) for k in UAV123_ATTRIBUTES)
    write_text_atomic(anno / "att" / f"{name}.txt", flags + "\n")


def write_train_annotations(out: Path, index: int, result: dict) -> None:
    folder = out / "train" / train_name(index)
    truth = result["truth"]
    absent = ~np.isfinite(truth.box[:, 0])
    cover = np.where(absent, 0, np.clip(np.ceil(truth.unoccluded * 8), 1, 8)).astype(int)
    cut = (truth.in_frame < 0.999) & ~absent
    write_text_atomic(folder / "groundtruth.txt", _box_lines(truth.box, "%.4f"))
    write_text_atomic(folder / "absence.label", "".join(f"{int(a)}\n" for a in absent))
    write_text_atomic(folder / "cover.label", "".join(f"{c}\n" for c in cover))
    write_text_atomic(folder / "cut_by_image.label", "".join(f"{int(c)}\n" for c in cut))
    w, h = result["size"]
    # The real files' line order: OSTrack's GOT-10k reader takes object_class from line index 5.
    write_text_atomic(folder / "meta_info.ini", (
        "[METAINFO]\nurl: synthetic\nbegin: 00:00:00\nend: 00:00:00\nanno_fps: 10Hz\n"
        "object_class: synthetic target\nmotion_class: moving\nmajor_class: synthetic\nroot_class: object\n"
        f"motion_adverb: smoothly\nresolution: ({w}, {h})\n"))


def _run_task(args: tuple[str, SequenceTask]) -> tuple[str, int, dict]:
    out, task = args
    result = render_sequence(task)
    if task.split in EVAL_SPLITS:
        write_test_annotations(Path(out), task.split, task.index, result)
    else:
        write_train_annotations(Path(out), task.index, result)
    return task.split, task.index, {"size": list(result["size"]), "frames": task.frames,
                                    "absent": int((~np.isfinite(result["truth"].box[:, 0])).sum()),
                                    "attributes": result["attributes"]}


def _prepare_out(out: Path) -> None:
    """Make ``out`` ready; only a previous synthetic set (with its manifest) is ever replaced."""
    existing = [p for p in (out / "train", *(out / s for s in EVAL_SPLITS)) if p.exists() and any(p.iterdir())]
    if existing and not (out / MANIFEST).is_file():
        raise FileExistsError(f"{out} already holds {existing[0].name}/ and is not a synthetic set "
                              f"(no {MANIFEST}); choose an empty or new folder")
    for p in existing:
        shutil.rmtree(p)
    out.mkdir(parents=True, exist_ok=True)


def generate_synthetic(out: Path, n_train: int = DEFAULT_TRAIN, n_test: int = DEFAULT_TEST, seed: int = 0,
                       frames: int | None = None, train_frames: int = TRAIN_FRAMES,
                       workers: int | None = None, n_val: int = 0) -> dict:
    """Write the synthetic benchmark under ``out`` (layout in the module docstring); return its manifest.

    ``frames`` is the length of each test sequence (default 250); training sequences have
    ``train_frames`` frames. ``n_val`` validation sequences (``OUT/val``, UAV123 layout) are drawn with
    the test split's settings from a random stream of their own, for choosing tracker settings.
    ``workers`` processes render sequences in parallel (default: up to 2).
    """
    out = Path(out)
    test_frames = frames or DEFAULT_TEST_FRAMES
    if min(n_train, n_test, n_val) < 0 or test_frames < 2 or train_frames < 2:
        raise ValueError("need n_train, n_val, n_test >= 0 and at least 2 frames per sequence")
    _prepare_out(out)
    tasks = [_make_task(out, "train", i, seed, train_frames) for i in range(n_train)]
    tasks += [_make_task(out, "val", i, seed, test_frames) for i in range(n_val)]
    tasks += [_make_task(out, "test", i, seed, test_frames) for i in range(n_test)]
    workers = workers or min(2, os.cpu_count() or 1)
    start = time.perf_counter()
    jobs = [(str(out), t) for t in tasks]
    if workers > 1 and len(tasks) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_run_task, jobs))
    else:
        results = [_run_task(j) for j in jobs]
    if n_train:
        write_text_atomic(out / "train" / "list.txt", "".join(f"{train_name(i)}\n" for i in range(n_train)))
    manifest = {
        "generator": "sbmvtrack.data.synthetic", "seed": seed,
        "train": {"layout": "GOT-10k", "dataset": "synthetic_train", "root": str(out), "sequences": n_train,
                  "frames": train_frames},
        "test": {"layout": "UAV123", "dataset": "synthetic", "root": str(out / "test"), "sequences": n_test,
                 "frames": test_frames},
        "val": {"layout": "UAV123", "dataset": "synthetic", "root": str(out / "val"), "sequences": n_val,
                "frames": test_frames},
        "sequences": {f"{split}/{train_name(i) if split == 'train' else test_name(i)}": info
                      for split, i, info in results},
    }
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=1) + "\n")
    manifest["seconds"] = round(time.perf_counter() - start, 2)
    return manifest


def cmd_synth(args: argparse.Namespace) -> int:
    """`sbmvtrack data synth OUT [--train N] [--test M] [--seed S] [--frames F]`."""
    n_train = DEFAULT_TRAIN if args.train is None else args.train
    n_test = DEFAULT_TEST if args.test is None else args.test
    try:
        manifest = generate_synthetic(Path(args.out), n_train, n_test, args.seed, args.frames)
    except (FileExistsError, ValueError) as err:
        print(f"error: {err}")
        return 2
    print(f"wrote {n_train} training sequences ({manifest['train']['frames']} frames, GOT-10k layout) to "
          f"{Path(args.out) / 'train'} and {n_test} test sequences ({manifest['test']['frames']} frames, "
          f"UAV123 layout, dataset 'synthetic') to {Path(args.out) / 'test'} in {manifest['seconds']} s")
    return 0
