"""Live sources of `sbmvtrack track`: the latest-frame policy bounds latency and counts drops, files drop
nothing, a real MJPEG stream through cv2.VideoCapture, a clean stop on SIGINT / SIGTERM, open errors."""

import http.server
import json
import signal
import socketserver
import subprocess
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from sbmvtrack.cli import main
from sbmvtrack.energy.accounting import layer_table
from sbmvtrack.tracking.api import Tracker
from sbmvtrack.tracking.backends import build_backend
from sbmvtrack.tracking.online import OnlineTracker
from sbmvtrack.tracking.sources import Capture, LiveSource, open_source
from sbmvtrack.tracking.video import LoopIO, frame_energy, track_source

W, H = 160, 120
INIT = np.array([34.0, 42.0, 20.0, 20.0])
CAMERA_PERIOD_S = 0.002  # 500 fps: several times faster than the tiny tracker on one thread
# Medians, not tails: on a loaded host one descheduled frame sets the p95 of 20 frames (seen in CI beside a
# training, p95 4.8 frame times), while a queue of every frame raises the median to about ten frame times.
LATENCY_BOUND = 3.0  # median latency below this many mean tracker frame times
# The frame taken is the newest: its wait (capture to the start of tracking) stays far below a frame time
# (keeping the oldest unread frame would wait about one frame time; a queue of every frame, ever longer).
WAIT_BOUND = 0.5


def _frame(i: int) -> np.ndarray:
    img = np.full((H, W, 3), 60, np.uint8)
    x, y = 34 + (i % 40), 42 + (i % 20)
    cv2.rectangle(img, (x, y), (x + 19, y + 19), (0, 0, 255), -1)
    return img


class FakeCamera:
    """A capture that delivers a frame every ``period`` seconds, on its own clock, like a camera."""

    def __init__(self, period: float, count: int) -> None:
        self.period, self.count, self.sent, self.released = period, count, 0, False
        self.start = time.perf_counter()

    def read(self):
        if self.sent >= self.count:
            return False, None
        due = self.start + self.sent * self.period
        time.sleep(max(0.0, due - time.perf_counter()))
        self.sent += 1
        return True, _frame(self.sent)

    def release(self) -> None:
        self.released = True


@pytest.fixture(scope="module")
def world(tmp_path_factory, tiny_checkpoint):
    tmp = tmp_path_factory.mktemp("live")
    cfg, model, ckpt = tiny_checkpoint
    return tmp, ckpt, cfg, model


def _tracker(cfg, model) -> Tracker:
    return Tracker(OnlineTracker(build_backend(model), cfg.tracker, cfg.model, record_rates=False))


def _run(cfg, model, source, frames: int):
    return track_source(_tracker(cfg, model), source, INIT, frame_energy(layer_table(model), cfg),
                        LoopIO(max_frames=frames))


def test_latest_frame_policy_bounds_latency_and_counts_dropped_frames(world):
    _, _, cfg, model = world
    camera = FakeCamera(CAMERA_PERIOD_S, count=100_000)
    result = _run(cfg, model, LiveSource(Capture(camera, "fake camera", "fake", 500.0), "latest"), 20)
    frame_ms = 1e3 * result.seconds / len(result.boxes)
    assert len(result.boxes) == 20 and result.dropped > 0
    assert np.median(result.latency_ms[1:]) < LATENCY_BOUND * frame_ms, (result.latency_ms, frame_ms)
    assert np.median(result.wait_ms[1:]) < WAIT_BOUND * frame_ms, (result.wait_ms, frame_ms)
    assert camera.released  # the reader thread ended and the capture was released


def test_a_queue_of_every_frame_is_what_the_latest_policy_avoids(world):
    """The control: with 'all', each read waits for the camera's next frame in turn and none is dropped."""
    _, _, cfg, model = world
    camera = FakeCamera(CAMERA_PERIOD_S, count=8)
    result = _run(cfg, model, LiveSource(Capture(camera, "fake camera", "fake", 500.0), "all"), 100)
    assert len(result.boxes) == 8 and result.dropped == 0 and camera.released


def test_a_reader_started_before_the_model_load_hands_over_a_fresh_first_frame():
    camera = FakeCamera(CAMERA_PERIOD_S, count=100_000)
    source = LiveSource(Capture(camera, "fake camera", "fake", 500.0), "latest")
    source.start()
    time.sleep(0.2)  # the model loads; the camera goes on
    frames = source.read()
    first = next(frames)
    assert first.index > 20 and time.perf_counter() - first.read_time < 0.1
    assert source.dropped == 0  # what was replaced before the first frame is no frame the tracker missed
    frames.close()
    assert camera.released


def _write_video(path, frames: int) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 25.0, (W, H))
    assert writer.isOpened()
    for i in range(frames):
        writer.write(_frame(i))
    writer.release()


def _records(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_a_file_source_keeps_every_frame(world, tmp_path, capsys):
    _, ckpt, _, _ = world
    video, res = tmp_path / "clip.mp4", tmp_path / "out.jsonl"
    _write_video(video, 10)
    assert main(["track", str(video), "--init", "34,42,20,20", "--checkpoint", str(ckpt), "--results",
                 str(res)]) == 0
    records = _records(res)
    assert [r["frame"] for r in records] == list(range(10)) and {r["dropped"] for r in records} == {0}
    assert records[0]["score"] is None and records[0]["ok"] is True and records[0]["box"] == [34, 42, 20, 20]
    assert all(r["latency_ms"] > 0 and isinstance(r["ok"], bool) for r in records[1:])
    assert all(a["time"] <= b["time"] for a, b in zip(records, records[1:], strict=False))
    err = capsys.readouterr().err
    assert "latency p50" in err and "p95" in err and "none dropped" in err
    assert main(["track", str(video), "--init", "34,42,20,20", "--checkpoint", str(ckpt), "--results", "-"]) == 0
    streamed = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["box"] for r in streamed] == [r["box"] for r in records]  # '-': the same JSON lines on stdout


class _MJPEG(http.server.BaseHTTPRequestHandler):
    """A multipart JPEG stream (what many IP cameras serve) at one frame per CAMERA_PERIOD_S."""

    def do_GET(self) -> None:  # noqa: N802 - the http.server name
        self.send_response(200)
        self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
        self.end_headers()
        try:
            for i in range(100_000):
                data = cv2.imencode(".jpg", _frame(i))[1].tobytes()
                self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n%s\r\n"
                                 % (len(data), data))
                time.sleep(CAMERA_PERIOD_S)
        except (BrokenPipeError, ConnectionResetError):
            pass

    def log_message(self, *args) -> None:
        pass


class _Server(socketserver.ThreadingMixIn, http.server.HTTPServer):
    daemon_threads = True


@pytest.fixture
def mjpeg_url():
    server = _Server(("127.0.0.1", 0), _MJPEG)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}/stream.mjpg"
    server.shutdown()
    server.server_close()


def test_an_mjpeg_stream_is_tracked_with_the_latest_frame(world, tmp_path, capsys, mjpeg_url):
    _, ckpt, _, _ = world
    res, out = tmp_path / "out.jsonl", tmp_path / "out.mp4"
    assert main(["track", mjpeg_url, "--init", "34,42,20,20", "--checkpoint", str(ckpt), "--results", str(res),
                 "--out", str(out), "--max-frames", "12", "--threads", "1"]) == 0
    records = _records(res)
    frames = [r["frame"] for r in records]
    assert len(records) == 12 and frames == sorted(set(frames))
    assert records[-1]["dropped"] >= sum(b - a - 1 for a, b in zip(frames, frames[1:], strict=False)) > 0
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 12
    cap.release()
    err = capsys.readouterr().err
    assert f"of stream {mjpeg_url}" in err and "frames dropped (latest-frame policy)" in err


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_mid_run_leaves_complete_results_and_a_playable_video(world, tmp_path, signum):
    _, ckpt, _, _ = world
    video, res, out = tmp_path / "long.mp4", tmp_path / "out.jsonl", tmp_path / "out.mp4"
    _write_video(video, 600)
    cmd = [sys.executable, "-m", "sbmvtrack.cli", "track", str(video), "--init", "34,42,20,20", "--checkpoint",
           str(ckpt), "--results", str(res), "--out", str(out), "--threads", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    partial = tmp_path / "out.jsonl.partial"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:
        if partial.exists() and len(partial.read_text().splitlines()) >= 5:
            break
        time.sleep(0.05)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-2000:]
    records = _records(res)
    assert 5 <= len(records) < 600 and [r["frame"] for r in records] == list(range(len(records)))
    assert f"stopped by {signal.Signals(signum).name}; tracked {len(records)} frames" in err
    cap = cv2.VideoCapture(str(out))
    decoded = 0
    while cap.read()[0]:
        decoded += 1
    cap.release()
    assert decoded == len(records)
    assert not partial.exists() and not list(tmp_path.glob(".*tmp*"))


@pytest.mark.parametrize("source, expect", [
    ("97", "cannot open camera 97 (capture backends tried: "),
    ("/dev/video97", "cannot open device /dev/video97 (capture backends tried: "),
    ("http://127.0.0.1:9/stream.mjpg", "cannot open stream http://127.0.0.1:9/stream.mjpg (capture backend FFMPEG)"),
    ("rtsp://127.0.0.1:9/live", "cannot open stream rtsp://127.0.0.1:9/live (capture backend FFMPEG)"),
])
def test_a_live_source_that_cannot_be_opened_is_one_error_line(world, tmp_path, capsys, source, expect):
    _, ckpt, _, _ = world
    res = tmp_path / "out.jsonl"
    assert main(["track", source, "--init", "34,42,20,20", "--checkpoint", str(ckpt), "--results", str(res)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expect in lines[0], lines
    assert not res.exists() and not (tmp_path / "out.jsonl.partial").exists()


def test_a_pipeline_without_gstreamer_names_the_backend(world, capsys):
    _, ckpt, _, _ = world
    if cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER):
        pytest.skip("this OpenCV has GStreamer: the pipeline would open")
    assert main(["track", "videotestsrc ! appsink", "--init", "34,42,20,20", "--checkpoint", str(ckpt)]) == 2
    err = capsys.readouterr().err
    assert "cannot open gstreamer videotestsrc ! appsink (capture backend GSTREAMER, which this OpenCV build " \
           "lacks)" in err


def test_the_latest_policy_on_a_file_is_refused(world, tmp_path, capsys):
    _, ckpt, _, _ = world
    video = tmp_path / "clip.mp4"
    _write_video(video, 3)
    assert main(["track", str(video), "--frame-policy", "latest", "--init", "34,42,20,20", "--checkpoint",
                 str(ckpt)]) == 2
    assert "--frame-policy latest is for cameras and streams" in capsys.readouterr().err
    assert open_source(str(video)).live is False
