"""The Python API (sbmvtrack.Tracker): the same boxes as `sbmvtrack track`, BGR / RGB / grayscale frames,
``ok`` against the threshold, the OpenCV-style adapter beside a real cv2.TrackerCSRT, a light import."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from sbmvtrack.cli import main
from sbmvtrack.evaluation.results import read_boxes

W, H, N = 160, 120, 8
INIT = (34.0, 42.0, 20.0, 20.0)


def _frame(i: int) -> np.ndarray:
    """BGR frame i: a red square drifting right and down over a coloured, textured background."""
    rng = np.random.default_rng(i)
    img = np.repeat(np.repeat(rng.integers(30, 200, (H // 8, W // 8, 3), dtype=np.uint8), 8, 0), 8, 1)
    x, y = 34 + 3 * i, 42 + 2 * i
    cv2.rectangle(img, (x, y), (x + 19, y + 19), (0, 0, 255), -1)
    return img


@pytest.fixture(scope="module")
def clip(tmp_path_factory, tiny_checkpoint):
    tmp = tmp_path_factory.mktemp("api")
    cfg, _, ckpt = tiny_checkpoint
    folder = tmp / "frames"
    folder.mkdir()
    for i in range(N):
        cv2.imwrite(str(folder / f"{i + 1}.png"), _frame(i))
    return ckpt, folder


def _api_boxes(ckpt, frames, **kwargs):
    from sbmvtrack import Tracker

    tracker = Tracker.from_checkpoint(ckpt, **kwargs)
    tracker.init(frames[0], INIT)
    results = [tracker.update(f) for f in frames[1:]]
    return np.array([INIT] + [r.box for r in results]), results


def test_api_gives_the_boxes_of_the_track_command_for_bgr_and_rgb(clip, tmp_path, capsys):
    ckpt, folder = clip
    text, jsonl = tmp_path / "boxes.txt", tmp_path / "boxes.jsonl"
    for res in (text, jsonl):
        assert main(["track", str(folder), "--init", ",".join(map(str, INIT)), "--checkpoint", str(ckpt),
                     "--results", str(res)]) == 0
    cli = read_boxes(text)
    records = [json.loads(line) for line in jsonl.read_text().splitlines()]
    np.testing.assert_allclose([r["box"] for r in records], cli, atol=1e-4)
    bgr = [cv2.imread(str(folder / f"{i + 1}.png")) for i in range(N)]
    rgb = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in bgr]
    from_bgr, results = _api_boxes(ckpt, bgr)
    from_rgb, _ = _api_boxes(ckpt, rgb, color="rgb")
    np.testing.assert_allclose(from_bgr, cli, atol=1e-3)
    np.testing.assert_allclose(from_rgb, cli, atol=1e-3)
    assert [r["score"] for r in records[1:]] == pytest.approx([r.score for r in results], abs=1e-6)
    swapped, _ = _api_boxes(ckpt, rgb)  # RGB frames read as BGR: the colours are wrong, so are the boxes
    assert not np.allclose(swapped, cli, atol=1e-3)


def test_ok_follows_the_threshold_and_the_box_is_always_returned(clip):
    ckpt, folder = clip
    frames = [_frame(i) for i in range(N)]
    _, everything = _api_boxes(ckpt, frames, threshold=0.0)
    _, nothing = _api_boxes(ckpt, frames, threshold=2.0)  # scores are at most 1
    assert all(r.ok for r in everything) and not any(r.ok for r in nothing)
    assert [r.box for r in nothing] == [r.box for r in everything]
    assert all(isinstance(r.score, float) and len(r.box) == 4 for r in nothing)


def test_grayscale_and_bgra_frames_are_accepted(clip):
    from sbmvtrack import Tracker

    ckpt, _ = clip
    tracker = Tracker.from_checkpoint(ckpt, threads=1)
    gray = [cv2.cvtColor(_frame(i), cv2.COLOR_BGR2GRAY) for i in range(3)]
    tracker.init(gray[0], INIT)
    assert all(np.isfinite(tracker.update(g).box).all() for g in gray[1:])
    tracker.init(cv2.cvtColor(_frame(0), cv2.COLOR_BGR2BGRA), INIT)
    bgra = tracker.update(cv2.cvtColor(_frame(1), cv2.COLOR_BGR2BGRA))
    tracker.init(_frame(0), INIT)
    assert bgra == tracker.update(_frame(1))  # alpha is dropped, the colours are read as BGR
    with pytest.raises(ValueError, match="color must be one of bgr, rgb"):
        Tracker(tracker.online, color="hsv")
    with pytest.raises(RuntimeError, match=r"update\(\) called before Tracker.init"):
        Tracker.from_checkpoint(ckpt).update(_frame(0))


def _drive(tracker, frames, box):
    """The OpenCV tracker protocol, exactly as a CSRT user writes it."""
    returned = tracker.init(frames[0], box)
    out = [tracker.update(f) for f in frames[1:]]
    return returned, out


def test_the_opencv_adapter_runs_where_a_csrt_tracker_runs(clip):
    from sbmvtrack import OpenCVTracker

    ckpt, _ = clip
    frames = [_frame(i) for i in range(N)]
    box = (34, 42, 20, 20)
    csrt_init, csrt_out = _drive(cv2.TrackerCSRT_create(), frames, box)
    ours_init, ours_out = _drive(OpenCVTracker.from_checkpoint(ckpt), frames, box)
    assert csrt_init is None and ours_init is None
    for (csrt_ok, csrt_box), (ok, ours_box) in zip(csrt_out, ours_out, strict=True):
        assert type(ok) is type(csrt_ok) is bool
        assert type(ours_box) is type(csrt_box) is tuple and len(ours_box) == len(csrt_box) == 4
        assert [type(v) for v in ours_box] == [type(v) for v in csrt_box] == [int] * 4

def test_the_opencv_adapter_box_is_the_api_box_in_whole_pixels(clip):
    from sbmvtrack import OpenCVTracker, Tracker

    ckpt, _ = clip
    frames = [_frame(i) for i in range(N)]
    adapter, api = OpenCVTracker.from_checkpoint(ckpt), Tracker.from_checkpoint(ckpt)
    adapter.init(frames[0], INIT)
    api.init(frames[0], INIT)
    for frame in frames[1:]:
        ok, box = adapter.update(frame)
        result = api.update(frame)
        assert ok == result.ok and adapter.last_result == result
        assert box == tuple(int(round(v)) for v in result.box)


def test_import_sbmvtrack_does_not_load_torch():
    code = ("import sys, sbmvtrack\nassert 'torch' not in sys.modules, 'torch loaded by import sbmvtrack'\n"
            "from sbmvtrack import Tracker, OpenCVTracker, TrackerResult\nassert 'torch' in sys.modules\n"
            "print(Tracker.__module__)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "sbmvtrack.tracking.api"
    with pytest.raises(AttributeError, match="no attribute 'Nope'"):
        import sbmvtrack

        sbmvtrack.Nope  # noqa: B018
