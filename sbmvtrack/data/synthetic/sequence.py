"""One synthetic sequence: its random stream, scene, motion and per-frame rendering."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .appearance import draw_look, make_ground, make_sprite, similar_look
from .motion import MAX_SIDE, MIN_SIDE, camera_path, draw_style, move, target_sizes
from .scene import apply_gain, drawn_box, illumination, paste, paste_sprite, plan_occluders
from .truth import Truth, attributes, record_frame

FRAME_SIZES = [(320, 240), (400, 300), (480, 270), (480, 360), (512, 288), (640, 360)]  # (w, h)
# Each split renders from its own random stream (numpy SeedSequence spawn key [seed, stream, index]), so
# train, val and test never share a sequence; the test stream is the one the benchmark always had.
SPLIT_STREAMS = {"train": 0, "test": 1, "val": 2}

FrameWriter = Callable[[str, np.ndarray], None]


@dataclass
class SequenceTask:
    split: str  # 'train' | 'val' | 'test'
    index: int
    seed: int
    frames: int
    frame_paths: list[str]


def render_sequence(task: SequenceTask, write_frame: FrameWriter) -> dict:
    """Render one sequence, handing frame t to ``write_frame(task.frame_paths[t], frame)``; return its
    ground truth and flags."""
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
        write_frame(task.frame_paths[t], frame)
        record_frame(truth, t, placed, occluders, cam[t], drawn_box(centres[t], wh[t]), size)
    return {"size": size, "truth": truth, "attributes": attributes(truth, style, cam)}
