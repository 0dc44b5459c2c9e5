"""The photo benchmark: made of real photographs, held out by source photo, with targets whose colours
are those of their surroundings; and the demo's two test splits pinned by a stored hash."""

from __future__ import annotations

import hashlib
import json
import sys
from concurrent.futures import ProcessPoolExecutor
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import pytest

from sbmvtrack.apps.experiments import FULL
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.photo import PHOTOS, SPLIT_SOURCES, PhotoSourceError, generate_photo_benchmark, sources
from sbmvtrack.data.photo import sequence as photo_sequence
from sbmvtrack.data.synthetic.sequence import SequenceTask, render_sequence
from sbmvtrack.data.synthetic.writer import BenchmarkPlan, encode_jpeg

# The demo's test splits (sbmvtrack.apps.demo.FULL, seed 0), pinned: per sequence the sha256 of its ground truth
# (boxes to 1e-3 px, UAV123 attributes) and the sha256 of every frame's file bytes (the JPEG the writer
# writes), both exact. The generators compute no pixel through a CPU-dependent kernel (sbmvtrack/data/
# synthetic/portable.py; tests/data/test_dispatch.py checks it under a lower dispatch level), so the bytes are
# the same on every x86-64 host with the packages of pyproject.toml. Each frame's channel means are kept too,
# only to say how far a changed split moved. Regenerate on purpose with `python -m tests.data.test_photo
# --pin`, and say so.
PINNED_SPLITS = Path(__file__).resolve().parents[1] / "fixtures" / "demo_test_splits.json"
# The colour checks, over COLOUR_SEQUENCES one-frame sequences of a split (one frame each: frames of a sequence
# share their target, so more sequences, not more frames, shrink the error). Measured over 384 sequences of
# each split (seed 0), per sequence:
# - target minus background (8 patches of its size elsewhere in the frame), saturation on a 0..1 scale and hue
#   spread (1 - resultant length of the hue angles): saturation -0.03 (the decoys' targets are their photo's
#   dullest regions), s.d. 0.26 (train) and 0.33 (test), so a standard error of 0.027 and 0.034 over 96; hue
#   +0.01, s.d. 0.20. Which region of which photo becomes the target varies that much, so this gap only bounds
#   a shortcut of the synthetic kind (+0.56 saturation, +0.48 hue spread) at 4 standard errors;
# - the target in the frame minus its own region of the photo, saturation: -0.015 (train) and -0.018 (test),
#   s.d. 0.065 and 0.033, so a standard error of 0.007 and 0.003 over 96. Pairing removes the choice of region,
#   so this one sees a rendering that makes the target stand out: x1.3 the target's saturation gives +0.083
#   and +0.078.
COLOUR_SEQUENCES = 96
BACKGROUND_SATURATION_TOLERANCE = 0.15
BACKGROUND_HUE_TOLERANCE = 0.10
RENDERED_SATURATION_TOLERANCE = 0.05

def _render(render, split: str, index: int, frames: int, seed: int = 0) -> tuple[dict, dict]:
    got: dict[str, np.ndarray] = {}
    task = SequenceTask(split, index, seed, frames, [str(t) for t in range(frames)])
    result = render(task, lambda path, frame: got.__setitem__(path, frame))
    return got, result


def test_every_photo_is_in_exactly_one_split():
    sources_by_split = [set(v) for v in SPLIT_SOURCES.values()]
    assert sum(len(s) for s in sources_by_split) == len(set().union(*sources_by_split))  # disjoint
    assert {p.source for p in PHOTOS} == set().union(*sources_by_split)
    assert all(p.licence for p in PHOTOS)


def test_a_split_renders_from_its_own_photos_only(monkeypatch):
    """Every photo a sequence reads (ground, target, distractors, clutter, occluders) is of its split."""
    seen: dict[str, set[str]] = {s: set() for s in SPLIT_SOURCES}
    split_now = {}
    real = sources.load_photo

    def spy(photo):
        seen[split_now["split"]].add(photo.source)
        return real(photo)

    monkeypatch.setattr(photo_sequence, "load_photo", spy)
    for split in SPLIT_SOURCES:
        split_now["split"] = split
        for i in range(3):
            _render(photo_sequence.render_photo_sequence, split, i, 4)
        assert seen[split] and seen[split] <= set(SPLIT_SOURCES[split]), split


def _colour_stats(pixels: np.ndarray) -> tuple[float, float]:
    hsv = cv2.cvtColor(np.ascontiguousarray(pixels).reshape(-1, 1, 3), cv2.COLOR_BGR2HSV).reshape(-1, 3)
    sat = hsv[:, 1].astype(np.float64) / 255.0
    theta = hsv[sat > 0.15, 0].astype(np.float64) * (2 * np.pi / 180.0)
    spread = 1.0 - abs(np.exp(1j * theta).mean()) if len(theta) else 0.0
    return float(sat.mean()), float(spread)


@cache
def colour_gaps(render, split: str, n: int) -> dict[str, np.ndarray]:
    """Per one-frame sequence (0..n-1) of ``render``'s ``split``: ``background``, (saturation, hue spread) of the
    target minus the mean of 8 background patches of its size elsewhere in the frame; and, where the result
    names its target object (the photo benchmark), ``region``, the target's saturation minus that of its own
    region of the photo. The target is the inner half of its box (of its region, for the photo)."""
    background, region = [], []
    for i in range(n):
        frames, result = _render(render, split, i, 1)
        frame = frames["0"]
        x, y, w, h = (int(v) for v in result["truth"].box[0])
        inner = frame[y + h // 4 : y + h - h // 4, x + w // 4 : x + w - w // 4]
        ih, iw = inner.shape[:2]
        rng = np.random.default_rng(i)
        patches = []
        while len(patches) < 8:
            px, py = int(rng.integers(0, frame.shape[1] - iw)), int(rng.integers(0, frame.shape[0] - ih))
            if px + iw < x or px > x + w or py + ih < y or py > y + h:
                patches.append(_colour_stats(frame[py : py + ih, px : px + iw]))
        background.append(np.subtract(_colour_stats(inner), np.mean(patches, axis=0)))
        if "target" in result:
            r = result["target"].region
            x0, y0 = int(r.cx - r.w / 4), int(r.cy - r.h / 4)
            source = r.photo[y0 : int(r.cy + r.h / 4) + 1, x0 : int(r.cx + r.w / 4) + 1]
            region.append(_colour_stats(inner)[0] - _colour_stats(source)[0])
    return {"background": np.array(background), "region": np.array(region)}


@pytest.mark.parametrize("split", ["train", "test"])
def test_targets_share_the_colour_statistics_of_their_background(split):
    sat, hue = colour_gaps(photo_sequence.render_photo_sequence, split, COLOUR_SEQUENCES)["background"].mean(axis=0)
    assert abs(sat) < BACKGROUND_SATURATION_TOLERANCE and abs(hue) < BACKGROUND_HUE_TOLERANCE, (sat, hue)


@pytest.mark.parametrize("split", ["train", "test"])
def test_targets_keep_the_colours_of_their_photo(split):
    sat = colour_gaps(photo_sequence.render_photo_sequence, split, COLOUR_SEQUENCES)["region"].mean()
    assert abs(sat) < RENDERED_SATURATION_TOLERANCE, sat


def test_the_colour_check_catches_the_synthetic_shortcut():
    """The background measure on the synthetic generator: saturated targets on a desaturated ground."""
    sat, hue = colour_gaps(render_sequence, "train", 12)["background"].mean(axis=0)
    assert sat > 3 * BACKGROUND_SATURATION_TOLERANCE and hue > 3 * BACKGROUND_HUE_TOLERANCE, (sat, hue)


def test_writes_the_layouts_the_readers_read(tmp_path):
    plan = BenchmarkPlan(n_train=2, n_test=2, test_frames=20, train_frames=10, n_val=1)
    manifest = generate_photo_benchmark(tmp_path, plan, workers=1)
    assert manifest["generator"] == "sbmvtrack.data.photo"
    test = build_dataset("synthetic", tmp_path / "test")
    assert test.sequence_names() == ["photo_001", "photo_002"]
    assert build_dataset("synthetic", tmp_path / "val").sequence_names() == ["photo_001"]
    train = build_dataset("synthetic_train", tmp_path)
    assert len(train.sequence_names()) == 2
    for seq in test:
        assert len(seq) == 20 and seq.visible[0]
        b = seq.boxes[seq.visible]
        image = cv2.imread(seq.frames[0])
        assert (b[:, 2:] >= 2).all() and (b[:, 0] + b[:, 2] <= image.shape[1]).all()


def test_sequences_change_appearance_and_are_deterministic():
    frames, result = _render(photo_sequence.render_photo_sequence, "train", 5, 30)
    again, result2 = _render(photo_sequence.render_photo_sequence, "train", 5, 30)
    assert all(np.array_equal(frames[k], again[k]) for k in frames)
    np.testing.assert_array_equal(result["truth"].box, result2["truth"].box)
    boxes = result["truth"].box[np.isfinite(result["truth"].box[:, 0])]
    assert np.ptp(boxes[:, 0]) > 0 and np.ptp(boxes[:, 2] * boxes[:, 3]) > 0  # it moves and changes size
    other, _ = _render(photo_sequence.render_photo_sequence, "train", 6, 30)
    assert not np.array_equal(frames["0"], other["0"])


def test_a_missing_photo_package_names_it(monkeypatch):
    monkeypatch.setattr(sources.importlib.util, "find_spec", lambda name: None)
    with pytest.raises(PhotoSourceError, match="skimage.*photos"):
        sources.photo_path(PHOTOS[0])


def _sequence_fingerprint(job: tuple[str, int]) -> dict:
    benchmark, index = job
    render = photo_sequence.render_photo_sequence if benchmark == "photo" else render_sequence
    frames = FULL.plan(benchmark).test_frames
    files, means = hashlib.sha256(), []

    def write(path: str, frame: np.ndarray) -> None:
        files.update(encode_jpeg(frame))  # the bytes write_jpeg writes to the frame's file
        means.append(frame.reshape(-1, frame.shape[-1]).mean(axis=0))

    result = render(SequenceTask("test", index, 0, frames, [str(t) for t in range(frames)]), write)
    truth = np.round(np.nan_to_num(result["truth"].box, nan=-1.0), 3)
    digest = hashlib.sha256(truth.tobytes() + repr(sorted(result["attributes"].items())).encode()).hexdigest()
    return {"truth_sha256": digest, "frames_sha256": files.hexdigest(),
            "frame_means": np.round(np.asarray(means), 3).tolist()}


def split_fingerprints(benchmark: str) -> list[dict]:
    jobs = [(benchmark, i) for i in range(FULL.plan(benchmark).n_test)]
    with ProcessPoolExecutor(max_workers=2) as pool:
        return list(pool.map(_sequence_fingerprint, jobs))


def pinned_difference(found: list[dict], pinned: list[dict]) -> str | None:
    """Why ``found`` is not the pinned split, or None."""
    if len(found) != len(pinned):
        return f"{len(found)} sequences, pinned {len(pinned)}"
    for i, (got, want) in enumerate(zip(found, pinned, strict=True)):
        if got["truth_sha256"] != want["truth_sha256"]:
            return f"sequence {i}: ground truth differs"
        if got["frames_sha256"] != want["frames_sha256"]:
            moved = np.abs(np.asarray(got["frame_means"]) - np.asarray(want["frame_means"])).max(axis=1)
            where = f"from frame {int(np.argmax(moved > 0))}" if moved.max() > 0 else "with the same means to 1e-3"
            return f"sequence {i}: frame bytes differ, {where}; means moved by up to {moved.max():.3f} grey levels"
    return None


@pytest.mark.parametrize("benchmark", ["photo", "synthetic"])
def test_the_demo_test_splits_are_pinned(benchmark):
    pinned = json.loads(PINNED_SPLITS.read_text())[benchmark]
    assert pinned_difference(split_fingerprints(benchmark), pinned) is None


def test_the_pin_sees_a_changed_sequence():
    pinned = json.loads(PINNED_SPLITS.read_text())["photo"]
    assert pinned_difference(pinned, pinned) is None
    means = np.asarray(pinned[0]["frame_means"])
    means[7:] += 0.5
    shifted = [dict(pinned[0], frames_sha256="0" * 64, frame_means=means.tolist()), *pinned[1:]]
    assert pinned_difference(shifted, pinned) == ("sequence 0: frame bytes differ, from frame 7; means moved by "
                                                  "up to 0.500 grey levels")
    same_means = [dict(pinned[0], frames_sha256="0" * 64), *pinned[1:]]
    assert "frame bytes differ, with the same means" in pinned_difference(same_means, pinned)
    reordered = [pinned[1], pinned[0], *pinned[2:]]
    assert pinned_difference(reordered, pinned) == "sequence 0: ground truth differs"
    other = _sequence_fingerprint(("photo", FULL.plan("photo").n_test))  # the next sequence of the stream
    assert pinned_difference([other], pinned[:1]) == "sequence 0: ground truth differs"


if __name__ == "__main__" and sys.argv[1:] == ["--pin"]:
    PINNED_SPLITS.parent.mkdir(exist_ok=True)
    PINNED_SPLITS.write_text(json.dumps({b: split_fingerprints(b) for b in ("photo", "synthetic")}) + "\n")
    print(f"wrote {PINNED_SPLITS}")
