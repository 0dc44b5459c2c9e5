"""Tracking a frame source end to end (the loop of ``sbmvtrack track``, :mod:`sbmvtrack.commands.track`):
the init box checks, the per-frame loop with latency and estimated energy, the box stream (text or JSON
lines, written to ``.partial`` and renamed when done), the annotated video, and the stop on a signal."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from sbmvtrack.data.boxtext import format_boxes
from sbmvtrack.foundation.fileio import default_file_mode
from sbmvtrack.tracking.sources import FileSource, Frame, LiveSource, TrackSourceError

if TYPE_CHECKING:  # the API module loads torch; this one is imported before the thread policy is set
    from sbmvtrack.foundation.config.schema import Config
    from sbmvtrack.tracking.api import Tracker

JSONL_SUFFIXES = (".jsonl", ".ndjson")
STDOUT = "-"


def parse_box(text: str) -> np.ndarray:
    """'x,y,w,h' (commas or spaces) -> float64 (4,); w, h must be > 0."""
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        box = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError as err:
        raise TrackSourceError(f"--init '{text}': expected four numbers x,y,w,h") from err
    if box.shape != (4,) or not np.isfinite(box).all():
        raise TrackSourceError(f"--init '{text}': expected four finite numbers x,y,w,h")
    if box[2] <= 0 or box[3] <= 0:
        raise TrackSourceError(f"--init '{text}': width and height must be > 0")
    return box


def check_init_box(box: np.ndarray, width: int, height: int) -> None:
    """The init box must lie inside the first frame (a box beyond it is almost always a wrong scale)."""
    x, y, w, h = (float(v) for v in box)
    if x < 0 or y < 0 or x + w > width or y + h > height:
        raise TrackSourceError(
            f"--init {x:g},{y:g},{w:g},{h:g} lies outside the first frame ({width}x{height} px): "
            f"need x >= 0, y >= 0, x + w <= {width}, y + h <= {height}")


# ----------------------------------------------------------------------------------------------
# Annotated video
# ----------------------------------------------------------------------------------------------


def annotate(frame_bgr: np.ndarray, box: np.ndarray, label: str) -> np.ndarray:
    """BGR copy of the frame with the box and a label strip at the top-left."""
    image = frame_bgr.copy()
    scale = max(0.4, image.shape[0] / 720.0)
    (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(image, (0, 0), (tw + 8, th + base + 8), (0, 0, 0), -1)
    cv2.putText(image, label, (4, th + 4), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    x, y, w, h = (int(round(float(v))) for v in box)
    thick = max(2, image.shape[0] // 360)
    cv2.rectangle(image, (x, y), (x + w, y + h), (0, 255, 0), thick)  # drawn last: never hidden by the label
    return image


class VideoSink:
    """cv2.VideoWriter into a temp file beside ``path``, renamed onto it by ``commit()``."""

    def __init__(self, path: str | os.PathLike, fps: float, size: tuple[int, int]) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        suffix = self.path.suffix or ".mp4"  # the container is chosen from the extension
        fd, self.tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=f".tmp{suffix}")
        os.close(fd)
        os.chmod(self.tmp, default_file_mode())  # mkstemp makes 0600 files; a video is shared like any output
        fourcc = cv2.VideoWriter_fourcc(*("MJPG" if suffix.lower() == ".avi" else "mp4v"))
        self.size = size
        self.writer = cv2.VideoWriter(self.tmp, fourcc, fps, size)
        if not self.writer.isOpened():
            self.discard()
            raise TrackSourceError(f"cannot write video {self.path} (OpenCV has no writer for '{suffix}')")

    def write(self, image_bgr: np.ndarray) -> None:
        self.writer.write(image_bgr)

    def commit(self) -> None:
        self.writer.release()  # writes the container's index: the file is playable from here on
        os.replace(self.tmp, self.path)

    def discard(self) -> None:
        if getattr(self, "writer", None) is not None:
            self.writer.release()
        if os.path.exists(self.tmp):
            os.unlink(self.tmp)


# ----------------------------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameRecord:
    """What ``--results`` records of one frame (see the module docstring)."""

    frame: int
    time: float
    box: np.ndarray
    score: float
    ok: bool
    latency_ms: float
    dropped: int

    def json_line(self) -> str:
        def finite(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return json.dumps({"frame": self.frame, "time": round(self.time, 6),
                           "box": [round(float(v), 4) for v in self.box], "score": finite(self.score),
                           "ok": self.ok, "latency_ms": finite(round(self.latency_ms, 3)),
                           "dropped": self.dropped}) + "\n"


class BoxStream:
    """Records written as they are tracked: to stdout, or appended to ``<path>.partial`` (flushed every
    frame) and renamed onto ``path`` by ``commit()``. JSON lines for a .jsonl / .ndjson path or for
    ``-`` (stdout), ``x,y,w,h`` text otherwise."""

    def __init__(self, path: str | os.PathLike | None) -> None:
        to_stdout = path is None or os.fspath(path) == STDOUT
        self.jsonl = path is not None and (to_stdout or Path(path).suffix.lower() in JSONL_SUFFIXES)
        self.path = None if to_stdout else Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial") if self.path else None
        self.count = 0
        self.file = None
        if self.partial is not None:
            self.partial.parent.mkdir(parents=True, exist_ok=True)
            self.file = open(self.partial, "w", encoding="utf-8")  # closed by commit() or close()

    def write(self, record: FrameRecord) -> None:
        line = record.json_line() if self.jsonl else format_boxes(
            np.asarray(record.box, dtype=np.float64).reshape(1, 4))
        if self.file is None:
            sys.stdout.write(line)
            sys.stdout.flush()
        else:
            try:
                self.file.write(line)
                self.file.flush()
            except OSError as err:
                raise OSError(err.errno, err.strerror, str(self.partial)) from err
        self.count += 1

    def commit(self) -> None:
        if self.file is None:
            return
        try:
            os.fsync(self.file.fileno())
            self.file.close()
            os.replace(self.partial, self.path)
        except OSError as err:
            raise OSError(err.errno, err.strerror, str(self.partial)) from err
        self.file = None

    def close(self) -> str | None:
        """After a failure: keep a .partial with tracked boxes (returns its path), drop an empty one."""
        if self.file is None:
            return None
        self.file.close()
        self.file = None
        if self.count > 1:  # more than the init box: work worth keeping
            return str(self.partial)
        self.partial.unlink(missing_ok=True)
        return None


# ----------------------------------------------------------------------------------------------
# Tracking
# ----------------------------------------------------------------------------------------------


@dataclass
class TrackResult:
    boxes: np.ndarray  # (N, 4) x, y, w, h
    scores: np.ndarray  # (N,) windowed peak; NaN on the init frame
    energy_mj: np.ndarray  # (N,) estimated energy of the frame's forward pass; 0 on the init frame
    seconds: float  # time spent in init + update (decoding, waiting and drawing excluded)
    latency_ms: np.ndarray  # (N,) capture to box; NaN for an unreadable folder frame
    wait_ms: np.ndarray  # (N,) capture to the start of tracking: how stale the frame was when taken
    wall_s: float = 0.0  # first frame read to last frame done
    dropped: int = 0  # frames a live source dropped (latest-frame policy)
    stopped_by: str | None = None  # "SIGINT" / "SIGTERM" when a signal ended the run


@dataclass
class _Run:
    """The loop's per-frame lists and state."""

    boxes: list
    scores: list
    energies: list
    latencies: list
    waits: list
    spent: float = 0.0
    size: tuple[int, int] | None = None
    shown: np.ndarray | None = None


def _check_size(run: _Run, frame: Frame, source: FileSource | LiveSource, init_box: np.ndarray) -> None:
    size = frame.image.shape[1], frame.image.shape[0]
    if run.size is None:
        run.size = size
        check_init_box(init_box, *size)
    elif size != run.size:
        raise TrackSourceError(f"{source.where(frame.index)}: frame is {size[0]}x{size[1]}, the first frame is "
                               f"{run.size[0]}x{run.size[1]}")


def _step(tracker: Tracker, run: _Run, frame: Frame, first: bool, init_box: np.ndarray, energy) -> tuple:
    """Track one decodable frame: (box, score, ok, latency ms, mJ); the frame's wait goes to ``run``."""
    start = time.perf_counter()
    run.waits.append((start - frame.read_time) * 1e3)
    if first:
        tracker.init(frame.image, init_box)
        box, score, ok = np.asarray(init_box, dtype=np.float64), float("nan"), True
    else:
        result = tracker.update(frame.image)
        box, score, ok = np.asarray(result.box), result.score, result.ok
    done = time.perf_counter()
    run.spent += done - start
    # Backends other than eager record no firing rates, so no energy (NaN).
    mj = 0.0 if first else (energy(tracker.last_rates) if tracker.last_rates else np.nan)
    return box, score, ok, (done - frame.read_time) * 1e3, mj


def _label(i: int, frame: Frame, score: float, mj: float) -> str:
    if i == 0:
        return f"#{frame.index} init"
    if frame.image is None:
        return f"#{frame.index}  unreadable frame, box held"
    return f"#{frame.index}  score {score:.2f}  {mj:.3f} mJ"


@dataclass(frozen=True)
class LoopIO:
    """What the tracking loop writes to, and when it stops besides the end of the source."""

    sink: VideoSink | None = None  # annotated video
    stream: BoxStream | None = None  # one record per frame
    stop: threading.Event | None = None  # set: end after the current frame
    max_frames: int | None = None


def frame_energy(table: list, cfg: Config) -> Callable[[dict], float]:
    """Firing rates of one forward pass -> its estimated energy (mJ), by the config's energy convention."""
    from sbmvtrack.energy.formula import estimate_for_config  # loads torch (through sbmvtrack.energy.accounting)

    return lambda rates: estimate_for_config(table, rates, cfg).energy_mj


def track_source(tracker: Tracker, source: FileSource | LiveSource, init_box: np.ndarray,
                 energy: Callable[[dict], float], io: LoopIO = LoopIO()) -> TrackResult:
    """Run ``tracker`` (a :class:`sbmvtrack.tracking.api.Tracker`) over ``source`` until it ends, ``io.stop``
    is set or ``io.max_frames`` frames are done; draws each frame into ``io.sink`` and writes each frame's
    record to ``io.stream`` when given. A frame the source could not decode (image None) keeps the previous
    box. ``energy`` turns a frame's firing rates into mJ (:func:`frame_energy`)."""
    sink, stream, stop, max_frames = io.sink, io.stream, io.stop, io.max_frames
    run, began = _Run([], [], [], [], []), None
    for i, frame in enumerate(source.read(stop)):
        began = frame.read_time if began is None else began
        if frame.image is None:  # skipped with a warning by the source
            box, score, ok, latency, mj = run.boxes[-1], float("nan"), False, float("nan"), 0.0
            run.waits.append(float("nan"))
        else:
            _check_size(run, frame, source, init_box)
            box, score, ok, latency, mj = _step(tracker, run, frame, i == 0, init_box, energy)
            run.shown = frame.image
        for values, v in ((run.boxes, box), (run.scores, score), (run.energies, mj), (run.latencies, latency)):
            values.append(v)
        if stream is not None:
            stream.write(FrameRecord(frame.index, frame.wall_time, box, score, ok, latency, source.dropped))
        if sink is not None:
            sink.write(annotate(run.shown, box, _label(i, frame, score, mj)))
        if max_frames is not None and i + 1 >= max_frames:
            break
    if not run.boxes:
        raise TrackSourceError(f"{source.name}: no frames could be read")
    wall = time.perf_counter() - began
    return TrackResult(np.asarray(run.boxes), np.asarray(run.scores), np.asarray(run.energies), run.spent,
                       np.asarray(run.latencies, dtype=np.float64), np.asarray(run.waits, dtype=np.float64), wall,
                       source.dropped,
                       getattr(stop, "signal_name", None))


class StopFlag(threading.Event):
    """Set by the first SIGINT / SIGTERM; ``signal_name`` says which."""

    signal_name: str | None = None


@contextlib.contextmanager
def stop_on_signals(signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> Iterator[StopFlag]:
    """The first of ``signals`` sets the flag (the run ends after the current frame) and puts the previous
    handlers back, so that a second one acts at once. Outside the main thread no handler can be set."""
    stop = StopFlag()
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return
    previous = {s: signal.getsignal(s) for s in signals}

    def handler(signum: int, _frame) -> None:
        stop.signal_name = signal.Signals(signum).name
        stop.set()
        for s, h in previous.items():
            signal.signal(s, h)

    for s in signals:
        signal.signal(s, handler)
    try:
        yield stop
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


@dataclass(frozen=True)
class TrackOutputs:
    """Where a tracked source goes."""

    video: Path | None = None  # annotated video
    results: str | os.PathLike | None = None  # box file, .jsonl file, "-" or None (stdout)
    fps: float | None = None  # of the video (default: the source's)
    max_frames: int | None = None  # stop after this many frames


def track_to_outputs(tracker: Tracker, source: FileSource | LiveSource, init_box: np.ndarray, size: tuple[int, int],
                     outputs: TrackOutputs) -> TrackResult:
    """Track ``source`` until it ends, ``max_frames`` or a signal, writing the box stream and the video;
    a failure keeps the boxes tracked so far (``.partial``) and never leaves a half-written video."""
    from sbmvtrack.energy.accounting import layer_table  # torch

    energy = frame_energy(layer_table(tracker.network), tracker.config)
    sink = VideoSink(outputs.video, outputs.fps or source.fps, size) if outputs.video else None
    stream = BoxStream(outputs.results)
    try:
        with stop_on_signals() as stop:
            result = track_source(tracker, source, init_box, energy, LoopIO(sink, stream, stop, outputs.max_frames))
        stream.commit()
        if sink is not None:
            sink.commit()
            sink = None
    except BaseException:
        kept = stream.close()
        if kept:
            print(f"note: the {stream.count} boxes tracked before the stop are in {kept}", file=sys.stderr)
        raise
    finally:
        if sink is not None:
            sink.discard()
    return result
