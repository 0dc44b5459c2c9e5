"""OpenCV reference trackers: each (tracker, sequence) in a fresh process, so reruns give the same boxes;
CSRT gets the ground-truth start box and every frame whole (full resolution, OpenCV's BGR order), and
so tracks a slowly moving textured target closely."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.datasets.base import Sequence
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.evaluation import baselines
from sbmvtrack.evaluation.baselines import run_opencv, track_opencv
from sbmvtrack.evaluation.results import read_boxes

H, W = 240, 320
START = (140.4, 100.6, 40.0, 30.0)  # x, y, w, h; the fractional corner is rounded for OpenCV's int rect
STEP = (0.6, 0.4)  # px per frame


def render(folder: Path, n: int = 30) -> tuple[Sequence, list[np.ndarray]]:
    """A textured target (saturated red / blue blocks) drifting over a dim noisy ground: PNG frames (exact)
    and the BGR arrays they hold."""
    rng = np.random.default_rng(0)
    ground = cv2.GaussianBlur(rng.integers(40, 110, (H, W, 3), dtype=np.uint8), (5, 5), 0)
    w, h = int(START[2]), int(START[3])
    blocks = rng.integers(0, 2, (h // 5 + 1, w // 5 + 1)).repeat(5, 0).repeat(5, 1)[:h, :w]
    patch = np.where(blocks[..., None] == 1, np.array([0, 0, 255], np.uint8), np.array([255, 60, 0], np.uint8))
    folder.mkdir(parents=True)
    frames, images, boxes = [], [], []
    for k in range(n):
        x, y = START[0] + k * STEP[0], START[1] + k * STEP[1]
        image = ground.copy()
        image[round(y):round(y) + h, round(x):round(x) + w] = patch
        path = folder / f"{k + 1:06d}.png"
        cv2.imwrite(str(path), image)
        frames.append(str(path))
        images.append(image)
        boxes.append((x, y, w, h) if k == 0 else (round(x), round(y), w, h))
    return Sequence("drift", frames, np.array(boxes), np.ones(n, bool), "synthetic"), images


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    x1, y1 = np.maximum(a[:, 0], b[:, 0]), np.maximum(a[:, 1], b[:, 1])
    x2, y2 = np.minimum(a[:, 0] + a[:, 2], b[:, 0] + b[:, 2]), np.minimum(a[:, 1] + a[:, 3], b[:, 1] + b[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    return inter / (a[:, 2] * a[:, 3] + b[:, 2] * b[:, 3] - inter)


class Spy:
    """An OpenCV tracker that records what it is given."""

    def __init__(self, inner) -> None:
        self.inner, self.images, self.rect = inner, [], None

    def init(self, image, rect):
        self.images.append(image.copy())
        self.rect = rect
        return self.inner.init(image, rect)

    def update(self, image):
        self.images.append(image.copy())
        return self.inner.update(image)


def test_csrt_is_given_the_start_box_and_every_frame_whole_in_bgr(tmp_path, monkeypatch):
    seq, images = render(tmp_path / "drift", n=6)
    spy = Spy(cv2.TrackerCSRT.create())
    monkeypatch.setattr(baselines, "_factories", lambda: {"csrt": lambda: spy})
    boxes, times = track_opencv("csrt", seq.frames, seq.boxes[0])
    assert spy.rect == (140, 101, 40, 30)  # the ground-truth box, rounded
    assert len(spy.images) == len(images) == len(times)
    for seen, drawn in zip(spy.images, images, strict=True):
        assert seen.shape == (H, W, 3) and np.array_equal(seen, drawn)  # full resolution, BGR as written
    assert tuple(spy.images[0][110, 150]) in {(0, 0, 255), (255, 60, 0)}  # the target's pure BGR colours
    np.testing.assert_array_equal(boxes[0], seq.boxes[0])


def test_csrt_tracks_a_slowly_drifting_textured_target(tmp_path):
    seq, _ = render(tmp_path / "drift")
    run_opencv("csrt", [seq], tmp_path / "csrt", workers=1)
    boxes = read_boxes(tmp_path / "csrt" / "drift.txt")
    overlap = iou(boxes, seq.boxes)
    # measured 0.9+; an init box 10 px off, or frames at half resolution, fall far below
    assert overlap.mean() > 0.8 and overlap[-5:].min() > 0.7


@pytest.mark.parametrize("tracker", ["mil"])
def test_reruns_give_identical_boxes(tmp_path, tracker):
    generate_synthetic(tmp_path / "data", BenchmarkPlan(n_train=0, n_test=2, seed=5, test_frames=12), workers=1)
    sequences = list(build_dataset("synthetic", tmp_path / "data" / "test"))
    for run in ("a", "b"):
        fps = run_opencv(tracker, sequences, tmp_path / run, workers=1)  # in one process these would differ
        assert fps > 0
    for seq in sequences:
        a, b = (read_boxes(tmp_path / run / f"{seq.name}.txt") for run in ("a", "b"))
        assert a.shape == (len(seq), 4) and (a == b).all()
