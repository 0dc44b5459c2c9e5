"""One sequence of the photo benchmark: its random stream, scene, motion and per-frame rendering.

The motion, visibility, ground truth and UAV123 attributes are the synthetic generator's
(:mod:`sbmvtrack.data.synthetic`); what differs is the material. The ground is a real photograph; the
target, its distractors, the static clutter and the occluders are regions of real photographs of the
same split (:mod:`.objects`), so the target shares the colour statistics of everything around it.
Within a sequence the target changes size and aspect, turns in plane, is occluded by photo patches,
and the frames see illumination changes, motion blur, JPEG artefacts and camera motion with shake.
In a share of the sequences the most salient object in view is a distractor, never the target.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from sbmvtrack.data.synthetic.appearance import Sprite
from sbmvtrack.data.synthetic.motion import Style, camera_path, draw_style, move, smooth_noise
from sbmvtrack.data.synthetic.portable import exp, line_blur
from sbmvtrack.data.synthetic.scene import Placed, apply_gain, illumination, paste, plan_occluders
from sbmvtrack.data.synthetic.sequence import FRAME_SIZES, FrameWriter, SequenceTask
from sbmvtrack.data.synthetic.truth import Truth, attributes, record_frame

from .objects import PhotoObject, bounding_box, draw_mask, pick_regions, saliency
from .sources import load_photo, split_photos

# Streams of their own (numpy SeedSequence spawn key [seed, stream, index]), apart from the synthetic
# generator's 0 / 1 / 2, so a photo sequence never repeats a synthetic one's random draws.
SPLIT_STREAMS = {"train": 10, "test": 11, "val": 12}
MIN_SIDE, MAX_SIDE = 6.0, 90.0
MAX_PAD = 320  # camera travel in ground pixels; more would zoom the ground photo into a blur


@dataclass
class PhotoStyle:
    motion: Style  # out-of-view, occlusions, distractors, illumination, fast bursts, camera speed
    clutter: int  # static photo patches on the ground
    decoy: bool  # the most salient object in view is a distractor
    rotation: float  # amplitude of the in-plane turn (radians)
    spin: float  # steady in-plane turn (radians per frame)
    shake: float  # camera shake (pixels, s.d.)
    blur: bool  # episodes of motion blur
    jpeg: int  # JPEG quality of a low-quality stream, 0 for none


def draw_photo_style(rng: np.random.Generator) -> PhotoStyle:
    motion = draw_style(rng)
    distractors = 0 if rng.random() < 0.2 else int(rng.integers(1, 5))
    motion = dataclasses.replace(motion, distractors=distractors, camera_speed=float(rng.uniform(0.3, 5.0)))
    return PhotoStyle(
        motion=motion, clutter=int(rng.integers(3, 12)), decoy=distractors > 0 and rng.random() < 0.3,
        rotation=float(rng.uniform(0.1, 0.6)) if rng.random() < 0.4 else 0.0,
        spin=float(rng.uniform(0.004, 0.02) * rng.choice([-1, 1])) if rng.random() < 0.1 else 0.0,
        shake=float(rng.uniform(0.5, 3.0)) if rng.random() < 0.4 else 0.0,
        blur=rng.random() < 0.3, jpeg=int(rng.integers(15, 46)) if rng.random() < 0.3 else 0)


def photo_sizes(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 2) w, h: a log-uniform base size and aspect (1:3 to 3:1, pedestrians to vehicles seen from
    above) with smooth scale and aspect changes."""
    s0 = math.exp(rng.uniform(math.log(12), math.log(48)))
    a0 = math.exp(rng.uniform(math.log(1 / 3), math.log(3)))
    s = s0 * exp(0.35 * smooth_noise(rng, n, 25.0))
    a = a0 * exp(0.25 * smooth_noise(rng, n, 30.0))
    return np.clip(np.stack([s * np.sqrt(a), s / np.sqrt(a)], 1), MIN_SIDE, MAX_SIDE)


def _photo_ground(rng: np.random.Generator, photo: np.ndarray, h: int, w: int) -> np.ndarray:
    ph, pw = photo.shape[:2]
    zoom = max(h / ph, w / pw) * rng.uniform(1.0, 1.4)
    size = (math.ceil(pw * zoom), math.ceil(ph * zoom))
    img = cv2.resize(photo, size, interpolation=cv2.INTER_AREA if zoom < 1 else cv2.INTER_LINEAR)
    if rng.random() < 0.5:
        img = img[:, ::-1]
    y0, x0 = int(rng.integers(0, img.shape[0] - h + 1)), int(rng.integers(0, img.shape[1] - w + 1))
    return np.ascontiguousarray(img[y0 : y0 + h, x0 : x0 + w])


def _make_object(rng: np.random.Generator, photo: np.ndarray, wh: np.ndarray, pick: str = "any",
                 boost: float = 1.0) -> PhotoObject:
    """An object of the base size ``wh`` cut from ``photo``: a random textured region, or the least
    ('dull') or most ('salient') salient of the candidates."""
    native = math.sqrt(wh[0] * wh[1]) * rng.uniform(1.0, 2.5)
    regions = pick_regions(rng, photo, float(wh[0] / wh[1]), native)
    if pick == "any":
        region = regions[int(rng.integers(len(regions)))]
    else:
        region = (min if pick == "dull" else max)(regions, key=saliency)
    power, feather = draw_mask(rng)
    return PhotoObject(region, power, feather, boost)


def _centred(frame: np.ndarray, sprite: Sprite, centre: np.ndarray) -> tuple[Placed, tuple[int, int]]:
    ch, cw = sprite.alpha.shape
    x0, y0 = int(round(centre[0] - cw / 2)), int(round(centre[1] - ch / 2))
    return paste(frame, sprite.bgr, sprite.alpha, x0, y0), (x0, y0)


def _angles(rng: np.random.Generator, n: int, style: PhotoStyle) -> np.ndarray:
    turn = style.rotation * smooth_noise(rng, n, 40.0) if style.rotation else np.zeros(n)
    return turn + style.spin * np.arange(n)


def _bake_clutter(rng: np.random.Generator, ground: np.ndarray, photos: list[np.ndarray], count: int) -> None:
    """Static photo patches of target-like sizes on the ground (they move with the camera)."""
    gh, gw = ground.shape[:2]
    for _ in range(count):
        wh = photo_sizes(rng, 1)[0]
        obj = _make_object(rng, photos[int(rng.integers(len(photos)))], wh)
        _centred(ground, obj.sprite(wh[0], wh[1], float(rng.uniform(-0.5, 0.5))), rng.random(2) * (gw, gh))


def _shake(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    if not sigma:
        return np.zeros((n, 2))
    return rng.normal(0, sigma, (n, 2)) + sigma * np.stack([smooth_noise(rng, n, 3.0)] * 2, 1)


def _blur_plan(rng: np.random.Generator, n: int, clean: int, on: bool) -> dict[int, np.ndarray]:
    """Frame -> motion-blur kernel, for 1-3 episodes after the clean start."""
    kernels: dict[int, np.ndarray] = {}
    for _ in range(int(rng.integers(1, 4)) if on else 0):
        t0, length = int(rng.integers(clean, max(clean + 1, n - 5))), int(rng.integers(5, 21))
        size, angle = int(rng.integers(3, 10)), float(rng.uniform(0, 180))
        k = _line_kernel(size, angle)
        for t in range(t0, min(n, t0 + length)):
            kernels[t] = k
    return kernels


def _line_kernel(size: int, angle: float) -> np.ndarray:
    """A size x size kernel: the middle row of ones turned by ``angle`` degrees about the centre and sampled
    bilinearly (zero outside), as cv2.warpAffine drew it, computed in float64; its weights sum to 1."""
    c, r = (size - 1) / 2, size // 2
    cos, sin = math.cos(math.radians(angle)), math.sin(math.radians(angle))
    qx, qy = np.arange(size, dtype=np.float64)[None, :] - c, np.arange(size, dtype=np.float64)[:, None] - c
    sx, sy = cos * qx - sin * qy + c, sin * qx + cos * qy + c  # where each kernel pixel samples the row
    k = np.maximum(0.0, 1.0 - np.abs(sy - r)) * np.clip(np.minimum(sx + 1.0, size - sx), 0.0, 1.0)
    return k / max(math.fsum(k.ravel().tolist()), 1e-6)


def _degrade(frame: np.ndarray, kernel: np.ndarray | None, jpeg: int) -> np.ndarray:
    if kernel is not None:
        frame = line_blur(frame, kernel)
    if jpeg:
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, jpeg])
        frame = cv2.imdecode(data, cv2.IMREAD_COLOR) if ok else frame
    return frame


def render_photo_sequence(task: SequenceTask, write_frame: FrameWriter) -> dict:
    """Render one photo sequence, handing frame t to ``write_frame(task.frame_paths[t], frame)``; return its
    ground truth and flags (the same contract as the synthetic generator's ``render_sequence``)."""
    rng = np.random.default_rng([task.seed, SPLIT_STREAMS[task.split], task.index])
    photos = [load_photo(p) for p in split_photos(task.split)]
    n = task.frames
    size = tuple(int(v) for v in FRAME_SIZES[int(rng.integers(len(FRAME_SIZES)))])
    style = draw_photo_style(rng)
    clean = min(10, n // 5) if task.split == "train" else min(30, n // 4)
    pad = int(min(MAX_PAD, style.motion.camera_speed * n * 0.4)) + 16
    ground_photo = int(rng.integers(len(photos)))
    ground = _photo_ground(rng, photos[ground_photo], size[1] + pad, size[0] + pad)
    _bake_clutter(rng, ground, photos, style.clutter)
    cam = camera_path(rng, n, style.motion.camera_speed, pad - 8) + 4
    shake = np.clip(np.round(_shake(rng, n, style.shake)), -4, 4).astype(np.int64)
    cam_eff = cam + shake  # the view; objects in the frame move against the shake
    wh = photo_sizes(rng, n)
    target_photo = photos[ground_photo if rng.random() < 0.5 else int(rng.integers(len(photos)))]
    target = _make_object(rng, target_photo, wh[0], "dull" if style.decoy else "any")
    centres = move(rng, n, size, wh, style.motion, clean)
    angles = _angles(rng, n, style)
    others = []
    for k in range(style.motion.distractors):
        same = rng.random() < 0.5
        dphoto = target_photo if same else photos[int(rng.integers(len(photos)))]
        dwh = np.clip(wh * rng.uniform(0.75, 1.3), MIN_SIDE, MAX_SIDE)
        salient = style.decoy and k == 0
        obj = _make_object(rng, dphoto, dwh[0], "salient" if salient else "any", 1.3 if salient else 1.0)
        others.append((obj, dwh, move(rng, n, size, dwh, None, clean), _angles(rng, n, style)))

    def occluder_sprite(r: np.random.Generator, radius: int) -> Sprite:
        side = 2.0 * radius + 1
        obj = _make_object(r, photos[int(r.integers(len(photos)))], np.array([side, side]))
        return obj.sprite(side, side * float(r.uniform(0.7, 1.3)), float(r.uniform(0, math.pi)))

    occluders = plan_occluders(rng, style.motion, centres, wh, cam, (size[0] + pad, size[1] + pad), clean,
                               make_sprite=occluder_sprite)
    gain = illumination(rng, n, size, style.motion.illumination)
    blur = _blur_plan(rng, n, clean, style.blur)
    truth = Truth(np.zeros((n, 4)), np.full((n, 4), np.nan), np.zeros(n), np.zeros(n), np.ones(n))
    for t in range(n):
        frame = ground[cam_eff[t, 1] : cam_eff[t, 1] + size[1], cam_eff[t, 0] : cam_eff[t, 0] + size[0]].copy()
        for obj, dwh, dcentres, dangles in others:
            _centred(frame, obj.sprite(dwh[t, 0], dwh[t, 1], dangles[t]), dcentres[t] - shake[t])
        sprite = target.sprite(wh[t, 0], wh[t, 1], angles[t])
        placed, (x0, y0) = _centred(frame, sprite, centres[t] - shake[t])
        for occ in occluders:
            paste(frame, occ.sprite.bgr, occ.sprite.alpha, occ.x - int(cam_eff[t, 0]), occ.y - int(cam_eff[t, 1]))
        frame = _degrade(apply_gain(frame, gain(t)), blur.get(t), style.jpeg)
        write_frame(task.frame_paths[t], frame)
        record_frame(truth, t, placed, occluders, cam_eff[t], bounding_box(sprite.alpha, x0, y0), size)
    flags = dataclasses.replace(style.motion, clutter=True)
    # the target object too: tests compare its rendered colours with those of its region of the photo
    return {"size": size, "truth": truth, "attributes": attributes(truth, flags, cam_eff), "target": target}
