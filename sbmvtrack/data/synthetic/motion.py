"""Motion of the synthetic scenes: smooth random signals, the camera path, target sizes and trajectories.

Every function draws from the generator it is given, in a fixed order, so a sequence is a
deterministic function of its random stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .portable import correlate_valid, exp, unit_variance

MIN_SIDE, MAX_SIDE = 8.0, 60.0


def smooth_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """Unit-variance Gaussian-filtered white noise of length n (correlation length ~sigma frames)."""
    half = int(3 * sigma) + 1
    taps = [math.exp(-0.5 * (i / sigma) * (i / sigma)) for i in range(-half, half + 1)]
    total = math.fsum(taps)
    raw = rng.standard_normal(n + 2 * half)
    return unit_variance(correlate_valid(raw, np.array([t / total for t in taps]))[:n])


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
    s = s0 * exp(0.3 * smooth_noise(rng, n, 25.0))
    a = a0 * exp(0.2 * smooth_noise(rng, n, 30.0))
    wh = np.stack([s * np.sqrt(a), s / np.sqrt(a)], 1)
    return np.clip(wh, MIN_SIDE, MAX_SIDE)


def _fully_outside(c: np.ndarray, wh: np.ndarray, size: tuple[int, int]) -> bool:
    return bool(c[0] + wh[0] / 2 < 0 or c[0] - wh[0] / 2 > size[0] or c[1] + wh[1] / 2 < 0
                or c[1] - wh[1] / 2 > size[1])


def _inside(c: np.ndarray, wh: np.ndarray, size: tuple[int, int], margin: float) -> bool:
    return bool(np.all(c - wh / 2 >= margin) and np.all(c + wh / 2 <= np.asarray(size) - margin))


def _speeds(rng: np.random.Generator, n: int, base: float, fast: bool, clean: int) -> np.ndarray:
    speed = base * exp(0.3 * smooth_noise(rng, n, 20.0))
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
