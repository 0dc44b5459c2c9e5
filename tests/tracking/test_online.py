"""The online tracker, driven by a real tiny SBMVTrack whose head outputs are pinned through their biases.

Zeroing a branch's last 1x1 conv weights and setting its bias makes that branch output a known
constant map, so the expected box, score and template-update decisions can be computed by hand.
"""

import copy
import math

import numpy as np
import pytest
import torch

from sbmvtrack.data.processing import box_to_crop, crop_square, normalize_image
from sbmvtrack.foundation.config.schema import ModelConfig, TrackerConfig
from sbmvtrack.models import build_model
from sbmvtrack.models.neuron import NILIF
from sbmvtrack.tracking.online import (
    OnlineTracker,
    as_rgb,
    clip_box,
    crop_box_to_image,
    damp_size,
    hann_window,
    window_score,
)

TEMPLATE, SEARCH, FEAT = 64, 128, 8


@pytest.fixture(scope="module")
def built_model():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    cfg = ModelConfig(embed_dims=[8, 16, 32, 48], num_heads=2, depths=[1, 1], head_channels=16,
                      template_size=TEMPLATE, search_size=SEARCH)
    return build_model(cfg).eval()


@pytest.fixture
def model(built_model):
    """A fresh copy per test: pin_head changes the weights, which must not leak into the next test."""
    return copy.deepcopy(built_model)


def pin_head(model, score_prob=None, size=None, offset=None):
    """Make the score / size / offset branches output constant maps."""
    with torch.no_grad():
        if score_prob is not None:
            model.head.score.out.weight.zero_()
            model.head.score.out.bias.fill_(math.log(score_prob / (1 - score_prob)))
        if size is not None:
            model.head.size.out.weight.zero_()
            model.head.size.out.bias.copy_(torch.tensor([math.log(s / (1 - s)) for s in size]))
        if offset is not None:
            model.head.offset.out.weight.zero_()
            model.head.offset.out.bias.copy_(torch.tensor(offset))


def _frames(n, h=240, w=320, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]


# ------------------------------------------------------------------------------------------ geometry


def test_hann_window_matches_numpy_hanning_without_zero_ends():
    win = hann_window(16, 16)
    np.testing.assert_allclose(win, np.outer(np.hanning(18)[1:-1], np.hanning(18)[1:-1]), atol=1e-12)
    assert win.min() > 0
    assert win.max() == pytest.approx(0.983, abs=1e-3)  # a centred peak is scaled by about 0.98


def test_window_power_trades_a_stronger_peak_for_a_central_one():
    """A raw peak of 1.0 one cell off the central four against 0.5 on one of them: the paper's window (power 1)
    keeps the strong peak, a squared window prefers the central cell; the window is off when disabled."""
    raw = torch.zeros(1, 1, 8, 8)
    raw[0, 0, 2, 2], raw[0, 0, 3, 3] = 1.0, 0.5

    def argmax(cfg: TrackerConfig) -> tuple[int, int]:
        flat = int(window_score(raw, cfg).flatten().argmax())
        return divmod(flat, 8)

    assert argmax(TrackerConfig()) == (2, 2)
    assert argmax(TrackerConfig(window_power=2.0)) == (3, 3)
    np.testing.assert_allclose(hann_window(8, 8, 2.0), hann_window(8, 8) ** 2, rtol=1e-12)
    assert torch.equal(window_score(raw, TrackerConfig(hann_window=False, window_power=2.0)), raw)


@pytest.mark.parametrize("box,prev", [
    ([100, 80, 30, 20], [95, 85, 28, 22]),  # interior, previous box offset from the target
    ([2, 3, 6, 5], [0, 0, 8, 8]),  # tiny target at the top-left border
    ([300, 220, 40, 30], [290, 215, 40, 30]),  # partly outside the bottom-right border
])
def test_crop_and_back_round_trip(box, prev):
    image = np.zeros((240, 320, 3), np.uint8)
    crop = crop_square(image, np.array(prev, float), 4.0, SEARCH)
    in_crop = box_to_crop(np.array(box, float), crop.center, crop.resize_factor, SEARCH)
    norm = np.array([in_crop[0] + in_crop[2] / 2, in_crop[1] + in_crop[3] / 2, in_crop[2], in_crop[3]]) / SEARCH
    np.testing.assert_allclose(crop_box_to_image(norm, crop, SEARCH), box, atol=1e-9)


def test_clip_box_cases():
    np.testing.assert_allclose(clip_box(np.array([10, 10, 20, 20]), 100, 80, 2.0), [10, 10, 20, 20])
    np.testing.assert_allclose(clip_box(np.array([-5, 70, 20, 20]), 100, 80, 2.0), [0, 70, 15, 10])
    # entirely right of the image: pulled back to a min-size box at the border
    np.testing.assert_allclose(clip_box(np.array([150, 10, 20, 20]), 100, 80, 2.0), [98, 10, 2, 20])
    # thinner than the floor: widened around its centre
    np.testing.assert_allclose(clip_box(np.array([50, 40, 0.5, 1.0]), 100, 80, 2.0), [49.25, 39.5, 2, 2])
    # the OSTrack-like 10 px floor inflates a 4x4 target
    np.testing.assert_allclose(clip_box(np.array([50, 40, 4, 4]), 100, 80, 10.0), [47, 37, 10, 10])
    # an image narrower than the floor: the full image width
    np.testing.assert_allclose(clip_box(np.array([0, 0, 1, 1]), 1, 5, 2.0), [0, 0, 1, 2])


def test_grayscale_and_rgba_frames_become_rgb():
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    for frame in (gray, gray[:, :, None]):
        rgb = as_rgb(frame)
        assert rgb.shape == (3, 4, 3) and (rgb[:, :, 1] == gray).all()
    assert as_rgb(np.zeros((3, 4, 4), np.uint8)).shape == (3, 4, 3)
    with pytest.raises(TypeError, match="uint8"):
        as_rgb(np.zeros((3, 4, 3), np.float32))
    with pytest.raises(ValueError, match="shape"):
        as_rgb(np.zeros((3, 4, 2), np.uint8))


# ------------------------------------------------------------------------------------------ decoding


def test_box_decoded_at_the_crop_centre_stays_put(model):
    """Hann off, uniform score: argmax is cell (0, 0); offsets put the decoded centre at crop pixel 63.5."""
    centre_cell = (SEARCH - 1) / 2 / SEARCH * FEAT  # 3.96875
    box = np.array([100.0, 80.0, 30.0, 20.0])
    rf = SEARCH / math.ceil(math.sqrt(30 * 20) * 4)
    pin_head(model, score_prob=0.5, size=[30 * rf / SEARCH, 20 * rf / SEARCH], offset=[centre_cell, centre_cell])
    tracker = OnlineTracker(model, TrackerConfig(hann_window=False), model.cfg)
    frames = _frames(4)
    tracker.init(frames[0], box)
    for frame in frames[1:]:
        out, score = tracker.track(frame)
        np.testing.assert_allclose(out, box, atol=1e-3)
        assert score == pytest.approx(0.5, abs=1e-6)


def test_box_decoded_at_the_windowed_argmax(model):
    """Uniform score: the raw argmax is the top-left cell, the Hann-windowed one a central cell."""
    pin_head(model, score_prob=0.9, size=[0.25, 0.25], offset=[0.0, 0.0])
    tracker = OnlineTracker(model, TrackerConfig(), model.cfg)
    box = np.array([140.0, 100.0, 32.0, 32.0])
    frames = _frames(2)
    tracker.init(frames[0], box)
    out, score = tracker.track(frames[1])
    rf = SEARCH / math.ceil(32 * 4)
    centre = box[:2] + box[2:] / 2
    # decoded centre (cells 3 or 4 of 8, offset 0) -> crop px 48 or 64 -> image via the crop's centre
    got = out[:2] + out[2:] / 2
    for axis in (0, 1):
        candidates = [centre[axis] + (c * SEARCH / FEAT - (SEARCH - 1) / 2) / rf for c in (3, 4)]
        assert min(abs(got[axis] - c) for c in candidates) < 1e-3, axis
    np.testing.assert_allclose(out[2:], [0.25 * SEARCH / rf] * 2, atol=1e-3)
    peak_window = hann_window(FEAT, FEAT).max()
    assert score == pytest.approx(0.9 * peak_window, abs=1e-5)


def test_rates_of_every_neuron_are_recorded(model):
    pin_head(model, score_prob=0.5, size=[0.2, 0.2], offset=[0.5, 0.5])
    tracker = OnlineTracker(model, TrackerConfig(), model.cfg)
    frames = _frames(2)
    tracker.init(frames[0], np.array([100.0, 100.0, 20.0, 20.0]))
    tracker.track(frames[1])
    neurons = {n for n, m in model.named_modules() if isinstance(m, NILIF)}
    assert set(tracker.last_rates) == neurons
    assert all(0.0 <= r <= 1.0 for r in tracker.last_rates.values())
    assert any(r > 0 for r in tracker.last_rates.values())
    silent = OnlineTracker(model, TrackerConfig(), model.cfg, record_rates=False)
    silent.init(frames[0], np.array([100.0, 100.0, 20.0, 20.0]))
    silent.track(frames[1])
    assert silent.last_rates == {}


# ------------------------------------------------------------------------------------------ templates


def _score_for_peak(peak):
    """Sigmoid output that gives a windowed peak of ``peak``."""
    return peak / hann_window(FEAT, FEAT).max()


def test_template_update_schedule(model):
    """Updates exactly at multiples of the interval whose windowed peak is > 0.7; Z1 is never replaced.

    The paper's interval is 25 frames; 5 shows the same schedule in a fifth of the frames."""
    assert (TrackerConfig().update_interval, TrackerConfig().update_threshold) == (25, 0.7)
    pin_head(model, size=[0.2, 0.2], offset=[0.5, 0.5])
    tracker = OnlineTracker(model, TrackerConfig(update_interval=5), model.cfg, record_rates=False)
    frames = _frames(17, seed=1)
    tracker.init(frames[0], np.array([140.0, 100.0, 24.0, 20.0]))
    z1 = tracker.z1.clone()
    assert torch.equal(tracker.z2, z1)  # Z2 starts as Z1
    # peak just above 0.7 on frames 1-6 and 13-16, just below on 7-12
    schedule = {i: (0.72 if i <= 6 or i > 12 else 0.68) for i in range(1, 17)}
    expected_z2 = z1
    for i in range(1, 17):
        pin_head(model, score_prob=_score_for_peak(schedule[i]))
        box, score = tracker.track(frames[i])
        assert score == pytest.approx(schedule[i], abs=1e-4)
        if i in (5, 15):
            expected_z2 = torch.from_numpy(normalize_image(crop_square(frames[i], box, 2.0, TEMPLATE).image))[None]
        assert torch.equal(tracker.z2, expected_z2), f"frame {i}"
        assert torch.equal(tracker.z1, z1), f"Z1 changed at frame {i}"
    assert tracker.update_frames == [5, 15]  # frame 10 had a peak of 0.68
    assert tracker.template_updates == 2


def test_update_interval_and_threshold_are_configurable(model):
    pin_head(model, score_prob=_score_for_peak(0.55), size=[0.2, 0.2], offset=[0.5, 0.5])
    frames = _frames(7, seed=2)
    strict = OnlineTracker(model, TrackerConfig(update_interval=3, update_threshold=0.6), model.cfg, record_rates=False)
    loose = OnlineTracker(model, TrackerConfig(update_interval=3, update_threshold=0.5), model.cfg, record_rates=False)
    for tracker in (strict, loose):
        tracker.init(frames[0], np.array([140.0, 100.0, 24.0, 20.0]))
        for frame in frames[1:]:
            tracker.track(frame)
    assert strict.update_frames == [] and loose.update_frames == [3, 6]


# ------------------------------------------------------------------------------------------ hard cases


@pytest.mark.parametrize("shape,box", [
    ((240, 320), [0.0, 0.0, 12.0, 9.0]),  # grayscale, target at the corner
    ((240, 320, 1), [310.0, 230.0, 10.0, 10.0]),  # HxWx1, target at the bottom-right border
    ((30, 20, 3), [5.0, 8.0, 10.0, 12.0]),  # frame smaller than the search crop
    ((240, 320, 3), [160.0, 120.0, 1.0, 1.0]),  # a 1x1 px target
])
def test_hard_cases_keep_the_box_inside_the_image(model, shape, box):
    pin_head(model, score_prob=0.9, size=[0.01, 0.01], offset=[0.5, 0.5])
    cfg = TrackerConfig(min_box_size=2.0)
    tracker = OnlineTracker(model, cfg, model.cfg)
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(6)]
    tracker.init(frames[0], np.array(box))
    h, w = shape[:2]
    for frame in frames[1:]:
        out, score = tracker.track(frame)
        assert np.isfinite(out).all() and 0 <= score <= 1
        assert out[0] >= 0 and out[1] >= 0 and out[0] + out[2] <= w + 1e-9 and out[1] + out[3] <= h + 1e-9
        assert out[2] >= min(2.0, w) - 1e-9 and out[3] >= min(2.0, h) - 1e-9


def test_grayscale_frame_tracks_like_its_rgb_copy(model):
    pin_head(model, score_prob=0.9, size=[0.2, 0.3], offset=[0.4, 0.6])
    with torch.no_grad():  # let the score depend on the image so that the comparison means something
        model.head.score.out.weight.normal_(0, 0.5)
    gray = [f[:, :, 0].copy() for f in _frames(4, seed=4)]
    results = []
    for frames in (gray, [np.repeat(g[:, :, None], 3, axis=2) for g in gray]):
        tracker = OnlineTracker(model, TrackerConfig(), model.cfg)
        tracker.init(frames[0], np.array([100.0, 90.0, 30.0, 25.0]))
        results.append([tracker.track(f) for f in frames[1:]])
    for (b1, s1), (b2, s2) in zip(*results, strict=True):
        np.testing.assert_array_equal(b1, b2)
        assert s1 == s2


def test_misuse_is_reported(model):
    tracker = OnlineTracker(model, TrackerConfig(), model.cfg)
    frame = np.zeros((50, 50, 3), np.uint8)
    with pytest.raises(RuntimeError, match="before init"):
        tracker.track(frame)
    with pytest.raises(ValueError, match="w, h > 0"):
        tracker.init(frame, np.array([1.0, 1.0, 0.0, 5.0]))
    with pytest.raises(ValueError, match="w, h > 0"):
        tracker.init(frame, np.array([np.nan, 1.0, 3.0, 5.0]))


def test_damp_size_interpolates_log_size_and_keeps_the_centre():
    prev, box = np.array([10.0, 10.0, 10.0, 10.0]), np.array([0.0, 0.0, 40.0, 40.0])  # centre 20,20; 4x larger
    np.testing.assert_allclose(damp_size(box, prev, 1.0), box)
    np.testing.assert_allclose(damp_size(box, prev, 0.0), [15.0, 15.0, 10.0, 10.0])
    np.testing.assert_allclose(damp_size(box, prev, 0.5), [10.0, 10.0, 20.0, 20.0])  # sqrt(10 * 40) = 20


@pytest.mark.parametrize("rate,expected_growth", [(1.0, 2.0), (0.5, math.sqrt(2.0)), (0.0, 1.0)])
def test_size_update_rate_damps_a_biased_size_branch(model, rate, expected_growth):
    # A size branch pinned to 1/2 of the search crop (factor 4) predicts 2 x sqrt(w h): 2x growth per frame.
    pin_head(model, score_prob=0.5, size=(0.5, 0.5), offset=(0.5, 0.5))
    tracker = OnlineTracker(model, TrackerConfig(size_update_rate=rate), model.cfg, record_rates=False)
    frames = _frames(2, h=480, w=640)
    tracker.init(frames[0], np.array([300.0, 220.0, 16.0, 16.0]))
    box, _ = tracker.track(frames[1])
    assert box[2] == pytest.approx(16.0 * expected_growth, rel=0.02)
