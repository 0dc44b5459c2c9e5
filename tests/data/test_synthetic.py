"""The synthetic UAV benchmark: deterministic, readable by the GOT-10k and UAV123-layout readers,
and made of moving, visible, textured targets."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest

from sbmvtrack.cli import main
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.synthetic import UAV123_ATTRIBUTES, generate_synthetic
from sbmvtrack.data.synthetic.writer import MANIFEST, BenchmarkPlan


def digest(root) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "synthetic.json"}


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    generate_synthetic(out, BenchmarkPlan(n_train=2, n_test=6, seed=3, test_frames=60, train_frames=16), workers=2)
    return out


def test_deterministic_for_a_seed(synth, tmp_path):
    again = tmp_path / "again"
    generate_synthetic(again, BenchmarkPlan(n_train=2, n_test=6, seed=3, test_frames=60, train_frames=16), workers=1)
    assert digest(synth) == digest(again)  # whatever the number of worker processes
    other = tmp_path / "other"  # another seed: one sequence is enough to see every frame change
    generate_synthetic(other, BenchmarkPlan(n_train=0, n_test=1, seed=4, test_frames=60), workers=1)
    theirs = digest(other / "test")
    ours = {name: sha for name, sha in digest(synth / "test").items() if name in theirs}
    assert ours.keys() == theirs.keys()
    assert all(ours[name] != theirs[name] for name in theirs if name.endswith(".jpg"))


# sha256 per split of a small generation (every frame's bytes and every annotation file, by relative
# path), with the pinned numpy and opencv-contrib builds of pyproject.toml, on any x86-64 CPU (the generator
# computes no pixel through a CPU-dependent kernel: tests/data/test_dispatch.py). A change here means the
# generator's output changed: every published synthetic number would change with it.
PINNED = {
    "train": "c6f30737f9e232b4fd7ac3b45b81611684bef8d47b08a227c6f05e7002c271ed",
    "val": "a880941110103edc689df0522ecfd88ac1b421b175b4005f95d750488825a865",
    "test": "214b5df031683c536a0cee5dac55257a99d0c26b4c0eb2dd823ed84ca7f4d464",
}


def split_hash(folder) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("small")
    plan = BenchmarkPlan(n_train=2, n_test=2, seed=3, test_frames=8, train_frames=8, n_val=2)
    generate_synthetic(out, plan, workers=1)
    return out


def test_each_split_is_the_pinned_generation(small):
    assert {split: split_hash(small / split) for split in PINNED} == PINNED


def test_train_validation_and_test_sequences_are_disjoint(small):
    frames = {split: {hashlib.sha256(p.read_bytes()).hexdigest() for p in (small / split).rglob("*.jpg")}
              for split in PINNED}
    assert len(frames["train"]) == 2 * 8 and len(frames["val"]) == len(frames["test"]) == 2 * 8  # no repeats
    for a, b in (("train", "val"), ("train", "test"), ("val", "test")):
        assert not frames[a] & frames[b], f"{a} and {b} share frames"
    boxes = {split: {p.read_text() for p in (small / split).rglob("*.txt") if p.parent.name == "UAV123"}
             for split in ("val", "test")}
    assert len(boxes["val"]) == len(boxes["test"]) == 2 and not boxes["val"] & boxes["test"]


def test_validation_sequences_have_their_own_length_and_the_manifest_says_so(tmp_path):
    """plan.val_frames: validation sequences of another length than the test ones, written in one pass,
    equal those of a plan whose test length is that length (each sequence's stream is its own), the test
    split is the pinned one, and the manifest describes every split as written."""
    out = tmp_path / "val_shorter"
    plan = BenchmarkPlan(n_train=0, n_test=2, seed=3, test_frames=8, train_frames=8, n_val=2, val_frames=5)
    manifest = generate_synthetic(out, plan, workers=1)
    assert (manifest["val"]["sequences"], manifest["val"]["frames"]) == (2, 5)
    assert (manifest["test"]["sequences"], manifest["test"]["frames"]) == (2, 8)
    assert json.loads((out / MANIFEST).read_text())["val"] == manifest["val"]
    assert split_hash(out / "test") == PINNED["test"]
    assert all(len(seq) == 5 for seq in build_dataset("synthetic", out / "val"))
    alone = tmp_path / "val_alone"
    generate_synthetic(alone, BenchmarkPlan(n_train=0, n_test=0, seed=3, test_frames=5, n_val=2), workers=1)
    assert split_hash(out / "val") == split_hash(alone / "val")


def test_a_larger_validation_split_begins_with_the_smaller_ones_sequences(small, tmp_path):
    """apps/experiments.LARGE_VAL relies on it: more validation sequences of the same seed
    keep the first ones, frames and boxes, whatever the other splits hold."""
    larger = tmp_path / "val_larger"
    generate_synthetic(larger, BenchmarkPlan(n_train=0, n_test=0, seed=3, test_frames=8, n_val=3), workers=1)
    names = build_dataset("synthetic", small / "val").sequence_names()
    assert len(build_dataset("synthetic", larger / "val").sequence_names()) == 3
    for name in names:
        assert split_hash(small / "val/data_seq/UAV123" / name) == split_hash(larger / "val/data_seq/UAV123" / name)
        annotations = sorted((small / "val/anno/UAV123").glob(f"{name}*"))
        assert annotations and all(a.read_bytes() == (larger / "val/anno/UAV123" / a.name).read_bytes()
                                   for a in annotations)
    other = tmp_path / "val_other_seed"
    generate_synthetic(other, BenchmarkPlan(n_train=0, n_test=0, seed=4, test_frames=8, n_val=2), workers=1)
    assert split_hash(other / "val") != split_hash(small / "val")  # the check can fail


def test_uav123_layout_reader_reads_the_test_set(synth):
    ds = build_dataset("synthetic", synth / "test")
    assert ds.sequence_names() == [f"synth_{k:03d}" for k in range(1, 7)]
    for seq in ds:
        assert len(seq) == 60 and seq.frames[0].endswith("synth_" + seq.name[-3:] + "/000001.jpg")
        assert seq.visible[0]  # the first box is the init box
        assert np.isnan(seq.boxes[~seq.visible]).all() and np.isfinite(seq.boxes[seq.visible]).all()
        assert set(seq.attributes) == set(UAV123_ATTRIBUTES)
        image = cv2.imread(seq.frames[0])
        h, w = image.shape[:2]
        assert 320 <= w <= 640 and 240 <= h <= 360
        b = seq.boxes[seq.visible]
        assert (b[:, 2:] >= 2).all() and (b[:, 2:] <= 60).all()
        assert (b[:, 0] >= 0).all() and (b[:, 0] + b[:, 2] <= w).all()


def test_got10k_reader_reads_the_training_set(synth):
    for name, root in (("got10k", synth), ("synthetic_train", synth / "train")):
        ds = build_dataset(name, root)
        assert ds.sequence_names() == ["GOT-10k_Train_000001", "GOT-10k_Train_000002"]
        seq = ds[1]
        assert len(seq) == 16 and seq.visible[0]
        absent = np.loadtxt(synth / "train" / seq.name / "absence.label").astype(bool)
        np.testing.assert_array_equal(seq.visible, ~absent)


def test_boxes_sit_on_the_saturated_target_and_the_target_moves(synth):
    ds = build_dataset("synthetic", synth / "test")
    static_iou = []
    for seq in ds:
        inside, outside = [], []
        for t in range(0, 60, 10):
            if not seq.visible[t]:
                continue
            hsv = cv2.cvtColor(cv2.imread(seq.frames[t]), cv2.COLOR_BGR2HSV).astype(float)
            x, y, w, h = seq.boxes[t].astype(int)
            inside.append(hsv[y : y + h, x : x + w, 1].mean())
            outside.append(hsv[..., 1].mean())
        assert np.mean(inside) > np.mean(outside) + 30  # targets are far more saturated than the ground
        b = seq.boxes[seq.visible]
        centres = b[:, :2] + b[:, 2:] / 2
        # the target travels: it gets at least two of its own sizes away from where it started
        assert np.linalg.norm(centres - centres[0], axis=1).max() > 2 * b[:, 2:].mean()
        step = np.linalg.norm(np.diff(centres, axis=0), axis=1)
        assert 1.0 <= np.median(step) < 0.5 * b[:, 2:].max()  # it moves on most frames, smoothly (learnable)
        static_iou.append(iou(seq.boxes[0], seq.boxes[seq.visible]).mean())
    assert np.mean(static_iou) < 0.35  # a box that stays where it started scores low


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    x1, y1 = np.maximum(a[0], b[:, 0]), np.maximum(a[1], b[:, 1])
    x2, y2 = np.minimum(a[0] + a[2], b[:, 0] + b[:, 2]), np.minimum(a[1] + a[3], b[:, 1] + b[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    return inter / (a[2] * a[3] + b[:, 2] * b[:, 3] - inter)


def test_cli_synth_and_refusing_a_foreign_folder(tmp_path, capsys):
    out = tmp_path / "cli"
    assert main(["data", "synth", str(out), "--train", "1", "--test", "1", "--frames", "12"]) == 0
    assert "UAV123 layout" in capsys.readouterr().out
    assert len(build_dataset("synthetic", out / "test")[0]) == 12
    assert main(["data", "synth", str(out), "--train", "0", "--test", "1", "--frames", "14"]) == 0  # regenerates
    assert len(build_dataset("synthetic", out / "test")[0]) == 14
    assert not (out / "train").exists()  # the whole earlier set was replaced
    foreign = tmp_path / "foreign"
    (foreign / "test").mkdir(parents=True)
    (foreign / "test" / "mine.txt").write_text("keep me")
    assert main(["data", "synth", str(foreign), "--train", "0", "--test", "1"]) == 2
    assert (foreign / "test" / "mine.txt").read_text() == "keep me"
