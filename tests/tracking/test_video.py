"""`sbmvtrack track` on a frame folder and on an mp4, the annotated video, per-frame energy, the errors."""

import cv2
import numpy as np
import pytest

from sbmvtrack.cli import main
from sbmvtrack.energy.accounting import layer_table
from sbmvtrack.energy.formula import estimate_energy
from sbmvtrack.evaluation.results import read_boxes
from sbmvtrack.foundation.runtime import available_cores
from sbmvtrack.tracking.api import Tracker
from sbmvtrack.tracking.online import OnlineTracker
from sbmvtrack.tracking.sources import open_source
from sbmvtrack.tracking.video import annotate, frame_energy, track_source

W, H, N = 160, 120, 12
INIT = np.array([34.0, 42.0, 20.0, 20.0])


def _frame(i: int) -> np.ndarray:
    """BGR frame i: a red square drifting right and down over a textured background."""
    rng = np.random.default_rng(i)
    img = np.repeat(np.repeat(rng.integers(30, 90, (H // 8, W // 8, 3), dtype=np.uint8), 8, 0), 8, 1)
    x, y = 34 + 3 * i, 42 + 2 * i
    cv2.rectangle(img, (x, y), (x + 19, y + 19), (0, 0, 255), -1)
    return img


@pytest.fixture(scope="module")
def setup(tmp_path_factory, tiny_checkpoint):
    tmp = tmp_path_factory.mktemp("track")
    cfg, model, ckpt = tiny_checkpoint
    frames = tmp / "frames"
    frames.mkdir()
    for i in range(N):  # 1.png ... 12.png: a lexical sort would put 10.png after 1.png
        cv2.imwrite(str(frames / f"{i + 1}.png"), _frame(i))
    video = tmp / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 15.0, (W, H))
    assert writer.isOpened()
    for i in range(N):
        writer.write(_frame(i))
    writer.release()
    return tmp, ckpt, frames, video, cfg, model


def _reference(ckpt, frames_rgb):
    """The boxes of the network `sbmvtrack track` runs (the checkpoint's fused eager backend), in-process.

    The same kernels as the command's, so the boxes must be equal on any CPU; against the unfused training
    graph they would not be: folding changes rounding at the ulp level, a pre-activation at x.5 can flip
    and the tracker's feedback carries it on (that equivalence is tests/models/test_fuse.py's, layer by layer).
    """
    tracker = Tracker.from_checkpoint(ckpt).online
    tracker.init(frames_rgb[0], INIT)
    return np.array([INIT] + [tracker.track(f)[0] for f in frames_rgb[1:]])


def _decode(path):
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        out.append(img)
    fps = cap.get(cv2.CAP_PROP_FPS)
    cap.release()
    return out, fps


def _init_arg():
    return ",".join(f"{v:g}" for v in INIT)


def test_track_frame_folder(setup, tmp_path, capsys):
    _, ckpt, frames, _, _, _ = setup
    out, res = tmp_path / "annotated.mp4", tmp_path / "boxes.txt"
    # --threads: the reference below runs at the count the CLI ran at (the default one is measured and
    # may differ; 1x1 convs then take another kernel, whose ulp-level change can flip a spike and the
    # tracker's feedback carries it on).
    assert main(["track", str(frames), "--init", _init_arg(), "--checkpoint", str(ckpt), "--out", str(out),
                 "--results", str(res), "--threads", str(available_cores())]) == 0
    boxes = read_boxes(res)
    assert boxes.shape == (N, 4) and np.allclose(boxes[0], INIT)
    rgb = [cv2.cvtColor(_frame(i), cv2.COLOR_BGR2RGB) for i in range(N)]  # numeric order
    np.testing.assert_allclose(boxes, _reference(ckpt, rgb), atol=1e-3)
    lexical = sorted(range(N), key=lambda i: f"{i + 1}.png")  # 1, 10, 11, 12, 2, ...
    assert not np.allclose(boxes, _reference(ckpt, [rgb[i] for i in lexical]), atol=1e-3)
    video, fps = _decode(out)
    assert len(video) == N and video[0].shape == (H, W, 3) and fps == pytest.approx(30.0)
    assert not list(tmp_path.glob(".*tmp*"))  # the temp video was renamed
    assert "tracked 12 frames (160x120)" in capsys.readouterr().err


def test_track_mp4_written_by_the_test(setup, tmp_path, capsys):
    _, ckpt, _, video, _, _ = setup
    out, res = tmp_path / "annotated.mp4", tmp_path / "boxes.txt"
    assert main(["track", str(video), "--init", _init_arg(), "--checkpoint", str(ckpt), "--out", str(out),
                 "--results", str(res), "--threads", "1"]) == 0
    decoded, fps_in = _decode(video)
    assert len(decoded) == N
    rgb = [cv2.cvtColor(f, cv2.COLOR_BGR2RGB) for f in decoded]
    np.testing.assert_allclose(read_boxes(res), _reference(ckpt, rgb), atol=1e-3)
    annotated, fps_out = _decode(out)
    assert len(annotated) == N and fps_out == pytest.approx(fps_in) == pytest.approx(15.0)


def test_no_energy_tracks_the_same_boxes_without_recording_rates(setup, tmp_path, capsys):
    _, ckpt, frames, _, _, _ = setup
    runs = {}
    for flag in ([], ["--no-energy"]):
        res = tmp_path / f"boxes{len(flag)}.txt"
        assert main(["track", str(frames), "--init", _init_arg(), "--checkpoint", str(ckpt), "--results", str(res),
                     "--threads", "1", *flag]) == 0
        runs[bool(flag)] = (read_boxes(res), capsys.readouterr().err)
    np.testing.assert_array_equal(runs[True][0], runs[False][0])  # rate recording only observes the network
    assert "mJ/frame (estimated)" in runs[False][1] and "mJ/frame" not in runs[True][1]


def test_boxes_go_to_stdout_without_results(setup, capsys):
    _, ckpt, frames, _, _, _ = setup
    assert main(["track", str(frames), "--init", _init_arg(), "--checkpoint", str(ckpt)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == N and lines[0] == "34.0000,42.0000,20.0000,20.0000"


def test_per_frame_energy_comes_from_that_frames_rates(setup):
    _, _, frames, _, cfg, model = setup
    table = layer_table(model)
    args = (cfg.energy.e_mac_pj, cfg.energy.e_ac_pj, cfg.model.neuron_levels, cfg.model.timesteps)
    tracker = Tracker(OnlineTracker(model, cfg.tracker, cfg.model))
    result = track_source(tracker, open_source(frames), INIT, frame_energy(table, cfg))
    assert result.energy_mj[0] == 0.0 and np.isnan(result.scores[0])  # the init frame has no forward pass
    replay = OnlineTracker(model, cfg.tracker, cfg.model)
    source = [cv2.cvtColor(_frame(i), cv2.COLOR_BGR2RGB) for i in range(N)]
    replay.init(source[0], INIT)
    expected = []
    for frame in source[1:]:
        replay.track(frame)
        expected.append(estimate_energy(table, replay.last_rates, *args).energy_mj)
    np.testing.assert_allclose(result.energy_mj[1:], expected, rtol=1e-12)
    stem = next(r.macs for r in table if r.fed_by is None) * cfg.energy.e_mac_pj * 1e-9
    dense = sum(r.macs for r in table) * cfg.energy.e_mac_pj * 1e-9
    assert np.all(result.energy_mj[1:] > stem) and np.all(result.energy_mj[1:] < dense)
    assert len(set(np.round(result.energy_mj[1:], 12))) > 1  # per frame, not one constant


def test_annotation_draws_the_box_and_label():
    frame = np.zeros((H, W, 3), np.uint8)
    frame[110, 150] = (255, 0, 0)  # BGR blue: the frame is drawn on as it is, no colour swap
    image = annotate(frame, np.array([60.0, 70.0, 30.0, 20.0]), "#3  score 0.91  1.234 mJ")
    assert tuple(image[110, 150]) == (255, 0, 0) and not frame[80, 60].any()  # a copy: the input is untouched
    assert tuple(image[80, 60]) == (0, 255, 0)  # left edge of the box, BGR green
    assert tuple(image[80, 75]) == (0, 0, 0)  # inside the box stays untouched
    assert image[:12, :40].max() > 200  # white (anti-aliased) label text at the top-left


@pytest.mark.parametrize("kind", ["missing", "text_file", "empty_folder", "bad_image"])
def test_unreadable_source_is_a_clear_error(setup, tmp_path, capsys, kind):
    _, ckpt, _, _, _, _ = setup
    if kind == "missing":
        source, expect = tmp_path / "nope.mp4", "source not found"
    elif kind == "text_file":
        source, expect = tmp_path / "notes.mp4", "not a video file"
        source.write_text("not a video\n")
    elif kind == "empty_folder":
        source, expect = tmp_path / "empty", "no .jpg/.jpeg/.png/.bmp frames"
        source.mkdir()
    else:
        source = tmp_path / "broken"  # a broken later frame is a warning (tests/commands/test_bad_input.py)
        source.mkdir()
        (source / "1.png").write_bytes(b"not a png")
        cv2.imwrite(str(source / "2.png"), _frame(1))
        expect = "cannot read frame image"
    res = tmp_path / "boxes.txt"
    assert main(["track", str(source), "--init", _init_arg(), "--checkpoint", str(ckpt), "--results",
                 str(res), "--out", str(tmp_path / "o.mp4")]) == 2
    err = capsys.readouterr().err
    assert expect in err and source.name in err
    assert not res.exists() and not (tmp_path / "o.mp4").exists()
    assert not list(tmp_path.glob(".*tmp*"))  # no temp video left behind


@pytest.mark.parametrize("init, expect", [
    ("150,42,20,20", "outside the first frame (160x120 px)"),
    ("-5,10,20,20", "outside the first frame"),
    ("10,110,20,20", "outside the first frame"),
    ("1,2,3", "expected four finite numbers"),
    ("1,2,a,4", "expected four numbers"),
    ("1,2,0,4", "width and height must be > 0"),
])
def test_bad_init_box_is_a_clear_error(setup, tmp_path, capsys, init, expect):
    _, ckpt, frames, _, _, _ = setup
    res = tmp_path / "boxes.txt"
    assert main(["track", str(frames), f"--init={init}", "--checkpoint", str(ckpt), "--results", str(res)]) == 2
    assert expect in capsys.readouterr().err
    assert not res.exists()


def test_frames_of_a_different_size_are_an_error(setup, tmp_path, capsys):
    _, ckpt, _, _, _, _ = setup
    folder = tmp_path / "mixed"
    folder.mkdir()
    cv2.imwrite(str(folder / "1.png"), _frame(0))
    cv2.imwrite(str(folder / "2.png"), cv2.resize(_frame(1), (W // 2, H // 2)))
    assert main(["track", str(folder), "--init", _init_arg(), "--checkpoint", str(ckpt)]) == 2
    assert "2.png: frame is 80x60, the first frame is 160x120" in capsys.readouterr().err


def test_missing_checkpoint_is_a_clear_error(setup, tmp_path, capsys):
    _, _, frames, _, _, _ = setup
    assert main(["track", str(frames), "--init", _init_arg(), "--checkpoint", str(tmp_path / "none.pt")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
