"""Crop geometry, padding masks, jitter statistics and training-sample assembly."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from sbmvtrack.data.processing import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    box_from_crop,
    box_to_crop,
    build_training_sample,
    crop_side,
    crop_square,
    finish_crop,
    flip_box_in_crop,
    jitter_box,
    normalize_image,
)
from sbmvtrack.foundation.config.schema import DataConfig, ModelConfig


def denormalize(x: np.ndarray) -> np.ndarray:
    """float32 CHW (RGB, ImageNet-normalized) -> float HWC RGB in 0..255."""
    return (x.transpose(1, 2, 0) * IMAGENET_STD + IMAGENET_MEAN) * 255.0


def target_image(h: int = 240, w: int = 320, box=(140, 100, 40, 30)) -> tuple[np.ndarray, np.ndarray]:
    """Grey ground with a pure-red (BGR) target rectangle and a blue right half of the target."""
    image = np.full((h, w, 3), 90, np.uint8)
    x, y, bw, bh = box
    image[y : y + bh, x : x + bw] = (0, 0, 255)
    image[y : y + bh, x + bw // 2 : x + bw] = (255, 0, 0)
    return image, np.array(box, float)


def test_box_maps_into_the_crop_and_back_within_1e4_px():
    rng = np.random.default_rng(0)
    for _ in range(2000):
        box = np.concatenate([rng.uniform(-50, 600, 2), rng.uniform(1, 300, 2)])
        center = tuple(rng.uniform(-100, 700, 2))
        rf = rng.uniform(0.05, 20)
        out = int(rng.choice([64, 128, 256]))
        back = box_from_crop(box_to_crop(box, center, rf, out), center, rf, out)
        assert np.abs(back - box).max() < 1e-4


def test_crop_side_and_box_land_on_the_target_pixels():
    image, box = target_image()
    crop = crop_square(image, box, 2.0, 128)
    assert crop.side == math.ceil(math.sqrt(40 * 30) * 2.0)
    assert crop.side == crop_side(box, 2.0)
    b = box_to_crop(box, crop.center, crop.resize_factor, 128)
    assert abs((b[0] + b[2] / 2) - 63.5) < 1e-9 and abs(b[2] - 40 * 128 / crop.side) < 1e-9
    x0, y0, x1, y1 = (int(round(v)) for v in (b[0] + 2, b[1] + 2, b[0] + b[2] - 2, b[1] + b[3] - 2))
    inside = crop.image[y0:y1, x0:x1].astype(float)
    assert (inside.sum(axis=2) > 200).all()  # only target colours (red, blue, their seam) inside the box
    ring = np.ones(crop.image.shape[:2], bool)
    ring[int(b[1]) - 3 : int(b[1] + b[3]) + 4, int(b[0]) - 3 : int(b[0] + b[2]) + 4] = False
    assert (crop.image[ring].max(axis=1) < 120).all()  # and no target colour outside it


def test_padding_mask_is_exact_at_unit_scale():
    image = np.full((40, 50, 3), 200, np.uint8)
    box = np.array([-5.0, 30.0, 10.0, 10.0])  # near the left and bottom borders
    crop = crop_square(image, box, 2.0, crop_side(box, 2.0))  # resize factor 1
    assert crop.resize_factor == 1.0
    zero = (crop.image == 0).all(axis=2)
    np.testing.assert_array_equal(crop.pad_mask, zero)
    assert crop.pad_mask.any() and not crop.pad_mask.all()


def test_padding_mask_after_resizing_differs_only_on_the_blended_border():
    image = np.full((100, 120, 3), 200, np.uint8)
    box = np.array([100.0, -10.0, 30.0, 24.0])
    crop = crop_square(image, box, 4.0, 256)
    zero = (crop.image == 0).all(axis=2)
    full = (crop.image == 200).all(axis=2)
    assert (zero <= crop.pad_mask).all()  # every all-zero pixel is marked padding
    assert (full <= ~crop.pad_mask).all()  # every untouched image pixel is marked image
    undecided = ~(zero | full)
    assert undecided.sum() <= 4 * 256  # the bilinear seam: at most a couple of pixel rows/columns
    # A crop completely outside the image is all padding.
    assert crop_square(image, np.array([1000.0, 1000.0, 5.0, 5.0]), 2.0, 64).pad_mask.all()


def test_search_jitter_statistics():
    rng = np.random.default_rng(1)
    box = np.array([100.0, 80.0, 40.0, 10.0])
    n = 20000
    jit = np.stack([jitter_box(box, 0.25, 3.0, rng) for _ in range(n)])
    log_scale = np.log(jit[:, 2:] / box[2:])
    assert abs(log_scale.mean()) < 0.01 and abs(log_scale.std() - 0.25) < 0.01
    assert abs(np.corrcoef(log_scale.T)[0, 1]) < 0.03  # w and h are jittered independently
    offset = (jit[:, :2] + jit[:, 2:] / 2) - (box[:2] + box[2:] / 2)
    unit = offset / np.sqrt(jit[:, 2] * jit[:, 3])[:, None]  # in units of sqrt(w'h')
    assert unit.min() >= -1.5 and unit.max() <= 1.5
    assert unit.min() < -1.49 and unit.max() > 1.49
    assert np.abs(unit.mean(axis=0)).max() < 0.02
    assert np.abs(unit.std(axis=0) - 3 / math.sqrt(12)).max() < 0.01  # uniform on +-1.5


def test_flip_box_in_crop_is_an_involution_consistent_with_pixel_mirroring():
    box = np.array([10.0, 20.0, 30.0, 5.0])
    np.testing.assert_allclose(flip_box_in_crop(flip_box_in_crop(box, 128), 128), box)
    img = np.zeros((1, 128), np.uint8)
    img[0, 10:40] = 1  # pixels 10..39 hold a box whose centre is 24.5 (pixel centres are integers)
    flipped_pixels = np.flatnonzero(img[0, ::-1])
    fb = flip_box_in_crop(np.array([9.5, 0, 30, 1]), 128)
    assert flipped_pixels.min() - 0.5 == pytest.approx(fb[0]) and flipped_pixels.max() + 0.5 == pytest.approx(
        fb[0] + fb[2])


GEOMETRY = ModelConfig(template_size=64, search_size=128)  # the paper's crop factors, small crops


def sample(data_cfg: DataConfig, seed: int, boxes=None) -> dict | None:
    image, box = target_image()
    boxes = boxes if boxes is not None else [box, box, box]
    return build_training_sample([image, image, image], boxes, data_cfg, GEOMETRY, np.random.default_rng(seed))


def test_training_sample_fields_and_box_contents():
    settings = DataConfig(gray_prob=0.0)  # gray: tested below
    seen_flip = set()
    for seed in range(40):
        s = sample(settings, seed)
        assert s is not None
        for view, size in (("z1", 64), ("z2", 64), ("x", 128)):
            assert s[view].shape == (3, size, size) and s[view].dtype == np.float32
            assert s[f"{view}_pad"].shape == (size, size) and s[f"{view}_pad"].dtype == bool
            b = s[f"{view}_box"].astype(float) * size
            rgb = denormalize(s[view])
            y0, x0 = max(0, int(b[1] + 2)), max(0, int(b[0] + 2))
            core = rgb[y0 : int(b[1] + b[3] - 2), x0 : int(b[0] + b[2] - 2)]
            # The box holds the target (red left half, blue right half), whatever the flips.
            assert core.size and (core.sum(axis=2) > 150).mean() > 0.95
            left = core[:, : core.shape[1] // 3].mean(axis=(0, 1))
            seen_flip.add(bool(left[2] > left[0]))  # blue on the left: this crop was mirrored
        for view in ("z1", "z2"):  # templates: no jitter, the target sits in the centre
            b = s[f"{view}_box"]
            assert abs(b[0] + b[2] / 2 - 0.5) < 0.01 and abs(b[1] + b[3] / 2 - 0.5) < 0.01
        x = s["x_box"]
        assert abs(x[0] + x[2] / 2 - 0.5) <= 1.5 / 4 + 0.02 and abs(x[1] + x[3] / 2 - 0.5) <= 1.5 / 4 + 0.02
    assert seen_flip == {True, False}


def test_gray_is_shared_by_the_three_views_and_brightness_is_bounded():
    s = sample(DataConfig(gray_prob=1.0, brightness=0.0), 3)
    for view in ("z1", "z2", "x"):
        rgb = denormalize(s[view])
        assert np.abs(rgb[..., 0] - rgb[..., 1]).max() < 0.05 and np.abs(rgb[..., 1] - rgb[..., 2]).max() < 0.05
    grey = 90.0  # the ground level of target_image: brightness x U(0.8, 1.2) per crop
    for seed in range(20):
        s = sample(DataConfig(gray_prob=0.0), seed)
        levels = [denormalize(s[v])[0:4, 0:4].mean() for v in ("z1", "z2")]
        for level in levels:
            assert grey * 0.8 - 1 <= level <= grey * 1.2 + 1


def test_channel_shuffle_is_shared_by_the_three_views_and_off_draws_nothing():
    settings = DataConfig(gray_prob=0.0, brightness=0.0, channel_shuffle_prob=1.0)
    orders = set()
    for seed in range(12):
        s = sample(settings, seed)
        # the target's left half is pure red, its right half pure blue (BGR in, RGB out): the brightest
        # channel of each half says where red and blue went; all three views must agree
        per_view = set()
        for view, size in (("z1", 64), ("z2", 64), ("x", 128)):
            b = s[f"{view}_box"].astype(float) * size
            core = denormalize(s[view])[int(b[1] + 2) : int(b[1] + b[3] - 2), int(b[0] + 2) : int(b[0] + b[2] - 2)]
            halves = core[:, : core.shape[1] // 3], core[:, -(core.shape[1] // 3) :]
            per_view.add(tuple(sorted(int(h.mean(axis=(0, 1)).argmax()) for h in halves)))
        assert len(per_view) == 1
        orders |= per_view
    assert len(orders) > 1  # the channels did move
    # Off (the default), the generator makes the draws it made before the option existed, so every
    # earlier recipe keeps its training pairs: the value it yields next was read off the code before.
    image, box = target_image()
    rng = np.random.default_rng(5)
    build_training_sample([image, image, image], [box, box, box], DataConfig(), GEOMETRY, rng)
    assert int(rng.integers(2**62)) == 2005841545345903983


def test_near_crops_replace_the_wide_offset_in_their_share_of_search_crops():
    def centre_offsets(settings: DataConfig, seeds: range) -> np.ndarray:
        boxes = np.stack([sample(settings, seed)["x_box"].astype(float) for seed in seeds])
        return np.abs(boxes[:, :2] + boxes[:, 2:] / 2 - 0.5).max(axis=1)  # in crop sides

    all_near = centre_offsets(DataConfig(near_crop_prob=1.0, near_center_jitter=0.0), range(30))
    assert all_near.max() < 0.01  # no offset: the target sits in the crop's centre, whatever its scale
    mixed = centre_offsets(DataConfig(near_crop_prob=0.5, near_center_jitter=0.0), range(300))
    assert 0.4 < (mixed < 0.01).mean() < 0.6
    assert mixed.max() > 0.3  # the others keep the wide offset (up to 1.5 / 4 of the crop side)


def test_rejection_of_degenerate_and_mostly_padded_views():
    settings = DataConfig()
    _, box = target_image()
    bad = box.copy()
    bad[2] = 0.0
    assert sample(settings, 0, [box, bad, box]) is None
    corner = np.array([-18.0, -14.0, 20.0, 16.0])  # mostly outside the image
    strict = DataConfig(max_pad_fraction=0.3)
    assert sample(strict, 0, [corner, box, box]) is None
    assert sample(settings, 0, [box, box, box]) is not None


def test_sample_is_a_function_of_the_generator_state():
    settings = DataConfig()
    a, b, c = sample(settings, 7), sample(settings, 7), sample(settings, 8)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["x"], c["x"])


def test_both_normalisations_give_the_bytes_they_gave_before_they_shared_one_function():
    # sha256 of the float32 outputs, taken from the two separate implementations before they were merged: the
    # tracker's input and the training crops, hence every trained weight, must not move by one ulp.
    image = (np.arange(5 * 7 * 3, dtype=np.uint32).reshape(5, 7, 3) * 37 % 256).astype(np.uint8)
    outputs = {
        "c5c19ac6341a0978ca2684d99a2db2eafb14885d4c9335a9eeea4761fcbc0e59": normalize_image(image),
        "59aea3a0c914269d35b7a9b6a77242a9b53c9c0987a9625e88446017ce9faf09": finish_crop(image, False, True, 1.13),
        "73ac7bedf9440f8eb6ef059662d8100a86a5aea5fa984c020390a60c97d93d42": finish_crop(image, True, False, 0.85),
    }
    for digest, x in outputs.items():
        assert x.dtype == np.float32 and x.shape == (3, 5, 7) and x.flags.c_contiguous
        assert hashlib.sha256(x.tobytes()).hexdigest() == digest


@pytest.mark.parametrize("factor", [4.0, 5.0])
def test_crop_sizes_and_factors_come_from_the_model_config(factor):
    geometry = ModelConfig(template_size=64, search_size=128, template_factor=factor / 2, search_factor=factor)
    image, box = target_image()  # a 40 x 30 target
    still = DataConfig(scale_jitter=0.0, center_jitter=0.0)
    s = build_training_sample([image] * 3, [box] * 3, still, geometry, np.random.default_rng(0))
    assert s["z1"].shape == (3, 64, 64) and s["x"].shape == (3, 128, 128)
    side = math.ceil(math.sqrt(40 * 30) * factor)
    assert s["x_box"][2] == pytest.approx(40 / side, rel=1e-5)
    assert s["z1_box"][2] == pytest.approx(40 / math.ceil(math.sqrt(40 * 30) * factor / 2), rel=1e-5)
