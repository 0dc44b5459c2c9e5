"""Crop geometry shared by training-pair processing and the online tracker (OSTrack-family convention).

A crop around a box (x, y, w, h) with a ``factor`` is a square of side ``ceil(sqrt(w*h) * factor)``
centred on the box centre (or on a jittered centre), top-left ``round(c - side/2)``, zero padded
where it leaves the image, and resized to ``out_size``; ``resize_factor = out_size / side``.
A point ``p`` of the image maps to ``(out_size - 1)/2 + (p - centre) * resize_factor`` in the crop;
``box_from_crop`` is its exact inverse.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from sbmvtrack.foundation.config.schema import DataConfig, ModelConfig


@dataclass
class Crop:
    image: np.ndarray  # (out, out, 3) uint8
    pad_mask: np.ndarray  # (out, out) bool, True where the crop lies outside the image
    center: tuple[float, float]  # image-space centre the crop geometry is anchored on
    resize_factor: float
    side: int


def crop_side(box: np.ndarray, factor: float) -> int:
    w, h = float(box[2]), float(box[3])
    return max(1, math.ceil(math.sqrt(max(w, 0.0) * max(h, 0.0)) * factor))


def crop_square(
    image: np.ndarray,
    box: np.ndarray,
    factor: float,
    out_size: int,
    center: tuple[float, float] | None = None,
    side: int | None = None,
) -> Crop:
    """Cut a zero-padded square crop around ``box`` and resize it to ``out_size``."""
    box = np.asarray(box, dtype=np.float64)
    if center is None:
        center = (box[0] + 0.5 * box[2], box[1] + 0.5 * box[3])
    cx, cy = float(center[0]), float(center[1])
    side = side if side is not None else crop_side(box, factor)
    x1 = round(cx - 0.5 * side)
    y1 = round(cy - 0.5 * side)
    x2, y2 = x1 + side, y1 + side
    h, w = image.shape[:2]
    pad_l, pad_t = max(0, -x1), max(0, -y1)
    pad_r, pad_b = max(0, x2 - w), max(0, y2 - h)
    patch = image[max(0, y1) : min(h, y2), max(0, x1) : min(w, x2)]
    if patch.size == 0:  # the crop lies entirely outside the image
        patch = np.zeros((side, side) + image.shape[2:], dtype=image.dtype)
    else:
        patch = cv2.copyMakeBorder(patch, pad_t, pad_b, pad_l, pad_r, cv2.BORDER_CONSTANT, value=0)
    resized = cv2.resize(patch, (out_size, out_size), interpolation=cv2.INTER_LINEAR)
    if resized.ndim == 2:
        resized = resized[:, :, None]
    rf = out_size / side
    pad_mask = np.ones((out_size, out_size), dtype=bool)
    vx1, vy1 = round(pad_l * rf), round(pad_t * rf)
    vx2, vy2 = out_size - round(pad_r * rf), out_size - round(pad_b * rf)
    if patch.size and vx2 > vx1 and vy2 > vy1:
        pad_mask[vy1:vy2, vx1:vx2] = False
    return Crop(resized, pad_mask, (cx, cy), rf, side)


def box_to_crop(box: np.ndarray, center: tuple[float, float], resize_factor: float, out_size: int) -> np.ndarray:
    """Map image-space (x, y, w, h) into crop pixels."""
    box = np.asarray(box, dtype=np.float64)
    bc = box[:2] + 0.5 * box[2:]
    wh = box[2:] * resize_factor
    c = (out_size - 1) / 2 + (bc - np.asarray(center)) * resize_factor
    return np.concatenate([c - 0.5 * wh, wh])


def box_from_crop(
    box: np.ndarray, center: tuple[float, float], resize_factor: float, out_size: int
) -> np.ndarray:
    """Exact inverse of :func:`box_to_crop`: crop pixels back to image-space (x, y, w, h)."""
    box = np.asarray(box, dtype=np.float64)
    wh = box[2:] / resize_factor
    c = np.asarray(center) + (box[:2] + 0.5 * box[2:] - (out_size - 1) / 2) / resize_factor
    return np.concatenate([c - 0.5 * wh, wh])


IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


def imagenet_chw(x: np.ndarray) -> np.ndarray:
    """float32 HWC RGB in [0, 1] -> float32 CHW, ImageNet-normalized; ``x`` is overwritten."""
    x -= IMAGENET_MEAN
    x /= IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def normalize_image(image: np.ndarray) -> np.ndarray:
    """uint8 HWC RGB -> float32 CHW, ImageNet-normalized (the tracker's crops)."""
    return imagenet_chw(image.astype(np.float32) / 255.0)


# ----------------------------------------------------------------------------------------------
# Training-sample assembly: jitter, crops, shared and per-crop augmentation (OSTrack family)
# ----------------------------------------------------------------------------------------------


VIEWS = ("z1", "z2", "x")


def jitter_box(box: np.ndarray, scale_jitter: float, center_jitter: float, rng: np.random.Generator) -> np.ndarray:
    """Search-region jitter: log-normal size per axis, then a uniform centre offset.

    With the defaults the offset is uniform in +-1.5 sqrt(w'h') per axis, w'h' being the jittered size.
    """
    box = np.asarray(box, dtype=np.float64)
    wh = box[2:] * np.exp(rng.standard_normal(2) * scale_jitter)
    max_offset = math.sqrt(wh[0] * wh[1]) * center_jitter
    center = box[:2] + 0.5 * box[2:] + max_offset * (rng.random(2) - 0.5)
    return np.concatenate([center - 0.5 * wh, wh])


def _center_jitter(s: DataConfig, rng: np.random.Generator) -> float:
    """This search crop's centre jitter: the near one with probability near_crop_prob (no draw when 0)."""
    if s.near_crop_prob > 0 and rng.random() < s.near_crop_prob:
        return s.near_center_jitter
    return s.center_jitter


def flip_box_in_crop(box: np.ndarray, out_size: int) -> np.ndarray:
    """Mirror a crop-pixel box horizontally; pixel i goes to out_size - 1 - i (see box_to_crop)."""
    box = np.asarray(box, dtype=np.float64).copy()
    box[0] = (out_size - 1) - (box[0] + box[2])
    return box


def finish_crop(image: np.ndarray, gray: bool, flip: bool, brightness: float,
                channels: np.ndarray | None = None) -> np.ndarray:
    """BGR uint8 crop -> RGB float32 CHW: channel order, gray, flip, brightness, ImageNet normalization."""
    if channels is not None:
        image = image[:, :, channels]
    if gray:
        g = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        image = cv2.merge([g, g, g])
    if flip:
        image = image[:, ::-1]
    x = image[:, :, ::-1].astype(np.float32) * np.float32(brightness / 255.0)
    np.clip(x, 0.0, 1.0, out=x)
    return imagenet_chw(x)


def _view_ok(box: np.ndarray, pad_mask: np.ndarray, out_size: int, max_pad: float) -> bool:
    if not np.isfinite(box).all() or box[2] < 1.0 or box[3] < 1.0:
        return False  # degenerate: the target is under one output pixel wide or tall
    cx, cy = box[0] + 0.5 * box[2], box[1] + 0.5 * box[3]
    if not (0.0 <= cx < out_size and 0.0 <= cy < out_size):
        return False
    return float(pad_mask.mean()) <= max_pad


def build_training_sample(
    images: list[np.ndarray], boxes: list[np.ndarray], data_cfg: DataConfig, model_cfg: ModelConfig,
    rng: np.random.Generator,
) -> dict[str, np.ndarray] | None:
    """Crop and augment (Z1, Z2, X) from BGR frames and image-space boxes; None when rejected.

    The crop geometry (sizes and factors) comes from ``model_cfg``, the jitter and augmentation from
    ``data_cfg`` (see the fields' comments there). Returns the training-batch fields of one sample
    (numpy): ``z1``, ``z2``, ``x`` (float32 CHW), ``*_box`` (normalized x, y, w, h in the crop) and
    ``*_pad`` (bool, True on padding). The draw order from ``rng`` is fixed, so a sample is a function
    of the generator's state.
    """
    s, m = data_cfg, model_cfg
    shared_gray = rng.random() < s.gray_prob
    shared_flip = rng.random() < s.flip_prob
    channels = None
    if s.channel_shuffle_prob > 0 and rng.random() < s.channel_shuffle_prob:  # no draw when off
        channels = rng.permutation(3)
    sample: dict[str, np.ndarray] = {}
    for view, image, box in zip(VIEWS, images, boxes, strict=True):
        box = np.asarray(box, dtype=np.float64)
        if not np.isfinite(box).all() or box[2] <= 0 or box[3] <= 0:
            return None
        if view == "x":
            size, anchor = m.search_size, jitter_box(box, s.scale_jitter, _center_jitter(s, rng), rng)
            factor = m.search_factor
        else:
            size, anchor, factor = m.template_size, box, m.template_factor
        crop = crop_square(image, anchor, factor, size)
        crop_box = box_to_crop(box, crop.center, crop.resize_factor, size)
        brightness = rng.uniform(max(0.0, 1.0 - s.brightness), 1.0 + s.brightness)
        flip = shared_flip != (rng.random() < s.view_flip_prob)  # shared flip, then the per-crop one
        if not _view_ok(crop_box, crop.pad_mask, size, s.max_pad_fraction):
            return None
        pad = crop.pad_mask
        if flip:
            crop_box = flip_box_in_crop(crop_box, size)
            pad = pad[:, ::-1]
        sample[view] = finish_crop(crop.image, shared_gray, flip, brightness, channels)
        sample[f"{view}_box"] = (crop_box / size).astype(np.float32)
        sample[f"{view}_pad"] = np.ascontiguousarray(pad)
    return sample
