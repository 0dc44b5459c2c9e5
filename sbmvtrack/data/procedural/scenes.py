"""Procedural training scenes: three frames (Z1, Z2, X) of one target among look-alikes, drawn on the fly.

A scene is a world texture the camera pans over, a target and up to five distractors. All of them take
their texture from the same source (one dead-leaves palette, or the same photographs), so the target
shares the statistics of its surroundings and only its match with the template finds it. Between the
three frames the target drifts in position, size, aspect, angle and illumination (a random walk from Z1
to Z2 to X); X may be partly occluded, motion-blurred and JPEG-compressed. The boxes are the tight boxes of
the target's own mask, occluded or not, as an annotator would draw them.

A scene is a function of its generator's state, with the same bytes on every x86 CPU (see textures.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .sprites import Sprite, place, shape_mask, soft_alpha
from .textures import add_grain, dead_leaves, draw_leaves, leaf_colours, photo_region, scene_palette

FRAME = 320  # frame side, px
PAN = 24  # the camera moves up to this many px per frame and axis
MIN_BOX = 4.0  # a target smaller than this (px, either side) rejects the scene


@dataclass(frozen=True)
class SceneSettings:
    """How hard a scene is; the defaults are the release recipe's."""

    size_range: tuple[float, float] = (16.0, 72.0)  # sqrt(w h) of the target in Z1, px (log-uniform)
    max_aspect: float = 3.0  # w:h from 1/max_aspect to max_aspect (log-uniform)
    max_distractors: int = 5
    look_alike_prob: float = 0.35  # a distractor cut from the target's own texture neighbourhood
    scale_step: float = 0.12  # s.d. of log size change per frame step
    angle_step: float = 0.12  # s.d. of the in-plane turn per frame step, radians
    occlusion_prob: float = 0.2  # X only
    blur_prob: float = 0.15  # X only
    jpeg_prob: float = 0.5  # per frame


class Texturer:
    """Draws textures of one scene: dead leaves of one palette, or regions of one scene's photos."""

    def __init__(self, rng: np.random.Generator, photos: tuple[np.ndarray, ...]) -> None:
        self.rng = rng
        self.photos = photos
        if photos:
            self.main = photos[int(rng.integers(len(photos)))]
        else:
            self.palette = scene_palette(rng)
            self.grain = float(rng.uniform(0.0, 0.5))

    def __call__(self, h: int, w: int) -> np.ndarray:
        rng = self.rng
        if self.photos:
            # mostly the scene's own photo (the target's surroundings); sometimes another one
            photo = self.main if rng.random() < 0.75 else self.photos[int(rng.integers(len(self.photos)))]
            return photo_region(photo, h, w, rng)
        return add_grain(dead_leaves(h, w, self.palette, rng), rng, self.grain)


def _sprite(texturer: Texturer, w: float, h: float, rng: np.random.Generator) -> Sprite:
    # textures at 1.5x the object's size, so that growing it between frames keeps its detail
    sw, sh = max(8, math.ceil(1.5 * w)), max(8, math.ceil(1.5 * h))
    mask = shape_mask(sh, sw, rng)
    return Sprite(texturer(sh, sw), soft_alpha(mask, int(rng.integers(0, 3))))


def _look_alike(target: Sprite, rng: np.random.Generator) -> Sprite:
    """A distractor of the target's texture, shifted and mirrored, under a new shape."""
    rgb = np.roll(target.rgb, (int(rng.integers(-4, 5)), int(rng.integers(-4, 5))), axis=(0, 1))
    if rng.random() < 0.5:
        rgb = rgb[:, ::-1]
    h, w = target.alpha.shape
    return Sprite(np.ascontiguousarray(rgb), soft_alpha(shape_mask(h, w, rng), int(rng.integers(0, 3))))


@dataclass
class _Pose:
    cx: float
    cy: float
    size: float
    aspect: float
    angle: float

    def wh(self) -> tuple[float, float]:
        r = math.sqrt(self.aspect)
        return self.size * r, self.size / r

    def step(self, rng: np.random.Generator, s: SceneSettings) -> _Pose:
        drift = 0.4 * self.size
        return _Pose(
            float(np.clip(self.cx + rng.normal(0.0, drift), 0.15 * FRAME, 0.85 * FRAME)),
            float(np.clip(self.cy + rng.normal(0.0, drift), 0.15 * FRAME, 0.85 * FRAME)),
            self.size * math.exp(float(rng.normal(0.0, s.scale_step))),
            self.aspect * math.exp(float(rng.normal(0.0, 0.5 * s.scale_step))),
            self.angle + float(rng.normal(0.0, s.angle_step)),
        )


def _random_pose(rng: np.random.Generator, s: SceneSettings, size: float) -> _Pose:
    return _Pose(float(rng.uniform(0.1, 0.9) * FRAME), float(rng.uniform(0.1, 0.9) * FRAME), size,
                 math.exp(float(rng.uniform(-math.log(s.max_aspect), math.log(s.max_aspect)))),
                 float(rng.normal(0.0, 0.3)))


def _finish(frame: np.ndarray, rng: np.random.Generator, s: SceneSettings, last: bool) -> np.ndarray:
    """Illumination, and for X motion blur; then JPEG artefacts (integer codec: the same bytes anywhere)."""
    # math.exp per channel: numpy's array exp dispatches on the instruction set
    gain = float(rng.uniform(0.75, 1.25)) * np.array([math.exp(v) for v in rng.normal(0.0, 0.05, 3)])
    frame = np.clip(np.rint(frame.astype(np.float64) * gain), 0, 255).astype(np.uint8)
    if last and rng.random() < s.blur_prob:
        k = int(rng.integers(3, 10))
        frame = cv2.blur(frame, (k, 1) if rng.random() < 0.5 else (1, k))  # uint8 box filter: integer sums
    if rng.random() < s.jpeg_prob:
        ok, buf = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(50, 96))])
        if ok:
            frame = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return frame


def _occlude(frame: np.ndarray, box: np.ndarray, texturer: Texturer, rng: np.random.Generator) -> None:
    """Cover part of the target with one opaque shape of the scene's texture or colours."""
    r = 0.3 * math.sqrt(box[2] * box[3]) * float(rng.uniform(0.6, 1.2))
    cx = box[0] + box[2] * float(rng.uniform(0.0, 1.0))
    cy = box[1] + box[3] * float(rng.uniform(0.0, 1.0))
    if texturer.photos:
        side = max(4, math.ceil(2 * r))
        patch = Sprite(texturer(side, side), soft_alpha(shape_mask(side, side, rng), 1))
        place(frame, patch, (cx, cy), (2 * r, 2 * r), float(rng.uniform(0, math.pi)))
    else:
        draw_leaves(frame, rng, np.array([cx]), np.array([cy]), np.array([r]), leaf_colours(texturer.palette, rng, 1))


def draw_scene(rng: np.random.Generator, photos: tuple[np.ndarray, ...] = (),
               settings: SceneSettings | None = None) -> tuple[list[np.ndarray], list[np.ndarray]] | None:
    """Three BGR uint8 frames (Z1, Z2, X) and the target's box in each; None when the target left the frame.

    ``photos`` empty: a dead-leaves scene; else a collage of those photographs.
    """
    s = settings or SceneSettings()
    texturer = Texturer(rng, photos)
    world = texturer(FRAME + 4 * PAN, FRAME + 4 * PAN)  # two pans of up to PAN px each way
    lo, hi = math.log(s.size_range[0]), math.log(s.size_range[1])
    pose = _random_pose(rng, s, math.exp(float(rng.uniform(lo, hi))))
    big = pose.size * math.exp(3 * s.scale_step)  # room for the random walk's growth
    target = _sprite(texturer, big * math.sqrt(pose.aspect), big / math.sqrt(pose.aspect), rng)
    distractors = []
    for _ in range(int(rng.integers(0, s.max_distractors + 1))):
        d_pose = _random_pose(rng, s, pose.size * math.exp(float(rng.normal(0.0, 0.35))))
        w, h = d_pose.wh()
        sprite = _look_alike(target, rng) if rng.random() < s.look_alike_prob else _sprite(texturer, w, h, rng)
        distractors.append((sprite, d_pose))
    frames, boxes = [], []
    ox, oy = 2 * PAN, 2 * PAN
    for t in range(3):
        if t:
            pose = pose.step(rng, s)
            ox += int(rng.integers(-PAN, PAN + 1))
            oy += int(rng.integers(-PAN, PAN + 1))
        frame = world[oy:oy + FRAME, ox:ox + FRAME].copy()
        for i, (sprite, d_pose) in enumerate(distractors):
            d_pose = d_pose.step(rng, s) if t else d_pose
            distractors[i] = (sprite, d_pose)
            place(frame, sprite, (d_pose.cx, d_pose.cy), d_pose.wh(), d_pose.angle)
        box = place(frame, target, (pose.cx, pose.cy), pose.wh(), pose.angle)
        if box is None or box[2] < MIN_BOX or box[3] < MIN_BOX:
            return None
        if t == 2 and rng.random() < s.occlusion_prob:
            _occlude(frame, box, texturer, rng)
        frames.append(_finish(frame, rng, s, last=t == 2))
        boxes.append(box)
    return frames, boxes
