"""Frame sources of `sbmvtrack track`: video files and frame folders, cameras and streams.

Every source yields :class:`Frame` records (BGR ``uint8`` image, source frame number, capture time).

- **Files** (a video file, a folder of images) yield every frame, in order; none is ever dropped.
- **Live sources** go through ``cv2.VideoCapture``: a camera index (``0``), a device path
  (``/dev/video0``), a stream URL (``rtsp://``, ``rtsps://``, ``rtmp://``, ``http(s)://``,
  ``udp://``, ``tcp://``, ``srt://``) or a GStreamer pipeline (a string with ``!``, needs an
  OpenCV built with GStreamer). Under the *latest* policy (their default) a reader thread keeps
  reading and holds only the newest frame: a frame the tracker did not take before the next one
  arrived is dropped and counted, so the tracker always works on the freshest frame and latency
  stays bounded when it is slower than the camera. Under the *all* policy frames are read when the
  tracker asks, as for files (the camera's or the stream's own buffer then decides what is lost).

A source that cannot be opened raises :class:`TrackSourceError` naming it and the capture backend.
"""

from __future__ import annotations

import os
import re
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sbmvtrack.data.datasets.textfiles import frame_number, list_images
from sbmvtrack.data.images import decode_bgr
from sbmvtrack.foundation.errors import SbmvtrackError

DEFAULT_FPS = 30.0
POLICIES = ("auto", "latest", "all")
CAPTURE_BACKENDS = ("auto", "v4l2", "ffmpeg", "gstreamer")
OPEN_TIMEOUT_MS = 5000  # a stream that does not answer fails in seconds, not at the library's default
_STREAM = re.compile(r"^(rtsps?|rtmp|https?|udp|tcp|srt)://", re.IGNORECASE)
_STOP_POLL_S = 0.1  # how often a wait for a frame looks at the stop flag


class TrackSourceError(SbmvtrackError, ValueError):
    """The source, a frame or the init box is unusable; the message names which and why."""


@dataclass
class Frame:
    """One frame of a source; ``image`` is None for a folder frame that could not be decoded."""

    index: int  # the source's frame number; with dropped frames the numbers have gaps
    image: np.ndarray | None
    wall_time: float  # time.time() when the frame was read: the capture timestamp
    read_time: float  # time.perf_counter() at the same moment: the latency's start


def _now_frame(index: int, image: np.ndarray | None) -> Frame:
    return Frame(index, image, time.time(), time.perf_counter())


# ----------------------------------------------------------------------------------------------
# Files
# ----------------------------------------------------------------------------------------------


@dataclass
class FileSource:
    """BGR frames of a video file or an image folder, read one at a time (every frame kept)."""

    path: Path
    fps: float
    frames: list[str] = field(default_factory=list)  # image files (folder sources only)
    live = False
    dropped = 0

    @property
    def name(self) -> str:
        return str(self.path)

    def where(self, index: int) -> str:
        return self.frames[index] if self.frames else f"{self.path} frame {index}"

    def read(self, stop: threading.Event | None = None) -> Iterator[Frame]:
        """Frames until the source ends or ``stop`` is set (image None: an unreadable folder frame)."""
        frames = self._folder() if self.path.is_dir() else self._video()
        for frame in frames:
            yield frame
            if stop is not None and stop.is_set():
                return

    def _folder(self) -> Iterator[Frame]:
        for i, name in enumerate(self.frames):
            image, why = decode_bgr(name)
            if image is None:
                if i == 0:
                    raise TrackSourceError(f"cannot read frame image ({why}): {name}; the first frame is needed "
                                           "to start")
                warnings.warn(f"skipping frame {name} ({why}); its box repeats the previous one", stacklevel=2)
            yield _now_frame(i, image)

    def _video(self) -> Iterator[Frame]:
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise TrackSourceError(f"cannot open video: {self.path}")
            announced, read = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0
            while True:
                ok, image = cap.read()
                if not ok:
                    break
                yield _now_frame(read, image)
                read += 1
            if announced > read + 1:  # containers may count one frame more than they hold
                warnings.warn(f"{self.path}: decoded {read} frames of the {announced} the file announces (a "
                              "truncated or damaged video?)", stacklevel=2)
        finally:
            cap.release()

    def first_size(self) -> tuple[int, int]:
        """(width, height) of the first frame (a folder's unreadable first frame raises)."""
        frames = self.read()
        try:
            frame = next(frames)
        except StopIteration as err:
            raise TrackSourceError(f"{self.path}: no frames could be read") from err
        finally:
            frames.close()  # releases the video capture now
        return frame.image.shape[1], frame.image.shape[0]


def _warn_numbering_gaps(folder: Path, frames: list[str]) -> None:
    """A frame missing from a numbered folder shifts nothing (boxes follow the files), but say so."""
    numbers = [frame_number(f) for f in frames]
    if None in numbers or len(set(numbers)) != len(numbers):
        return  # not one number per frame: nothing to compare
    missing = sorted(set(range(min(numbers), max(numbers) + 1)) - set(numbers))
    if missing:
        shown = ", ".join(str(n) for n in missing[:5]) + (", ..." if len(missing) > 5 else "")
        warnings.warn(f"{folder}: {len(missing)} frame number(s) missing between {min(numbers)} and "
                      f"{max(numbers)} ({shown}); tracking the {len(frames)} frames present, one box each",
                      stacklevel=3)


def open_file_source(source: str | os.PathLike) -> FileSource:
    """Check that ``source`` exists and holds at least one decodable frame."""
    path = Path(source)
    if not path.exists():
        raise TrackSourceError(f"source not found: {path}")
    if path.is_dir():
        frames = list_images(path)
        if not frames:
            raise TrackSourceError(f"{path}: no .jpg/.jpeg/.png/.bmp frames in this folder")
        _warn_numbering_gaps(path, frames)
        return FileSource(path, DEFAULT_FPS, frames)
    cap = cv2.VideoCapture(str(path))
    try:
        ok = cap.isOpened() and cap.read()[0]
        fps = float(cap.get(cv2.CAP_PROP_FPS)) if ok else 0.0
    finally:
        cap.release()
    if not ok:
        raise TrackSourceError(f"cannot read a frame from {path}: not a video file OpenCV can decode")
    return FileSource(path, fps if np.isfinite(fps) and fps > 0 else DEFAULT_FPS)


# ----------------------------------------------------------------------------------------------
# Live sources
# ----------------------------------------------------------------------------------------------


def live_kind(text: str) -> str | None:
    """'camera', 'device', 'stream' or 'gstreamer' for a live source; None for a file or folder."""
    if text.isdigit():
        return "camera"
    if text.startswith("/dev/"):
        return "device"
    if _STREAM.match(text):
        return "stream"
    if "!" in text and not os.path.exists(text):
        return "gstreamer"
    return None


def _api(kind: str, backend: str) -> int:
    if backend not in CAPTURE_BACKENDS:
        raise TrackSourceError(f"capture backend '{backend}': not one of {', '.join(CAPTURE_BACKENDS)}")
    if backend != "auto":
        return getattr(cv2, f"CAP_{backend.upper()}")
    return {"gstreamer": cv2.CAP_GSTREAMER, "stream": cv2.CAP_FFMPEG}.get(kind, cv2.CAP_ANY)


def _backend_label(kind: str, api: int) -> str:
    """The capture backend(s) OpenCV uses for ``api``, for an error message."""
    registry = cv2.videoio_registry
    if api != cv2.CAP_ANY:
        name = registry.getBackendName(api)
        return f"capture backend {name}" + ("" if registry.hasBackend(api) else ", which this OpenCV build lacks")
    # an index opens through the camera backends, a device path (a name) through the stream ones
    listed = registry.getCameraBackends() if kind == "camera" else registry.getStreamBackends()
    tried = [registry.getBackendName(b) for b in listed if registry.hasBackend(b)]
    return f"capture backends tried: {', '.join(tried) or 'none available'}"


@dataclass
class Capture:
    """An opened ``cv2.VideoCapture`` (or any object with ``read()`` / ``release()``) and what it is."""

    capture: object
    name: str  # e.g. "camera 0", "stream rtsp://..."
    backend: str  # the backend that opened it, for messages
    fps: float


def open_capture(text: str, backend: str = "auto") -> Capture:
    """Open a live source with ``cv2.VideoCapture``; raises TrackSourceError naming it and the backend."""
    kind = live_kind(text)
    if kind is None:
        raise TrackSourceError(f"{text}: not a camera index, device, stream URL or GStreamer pipeline")
    api = _api(kind, backend)
    target: int | str = int(text) if kind == "camera" else text
    name = f"{kind} {text}"
    params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, OPEN_TIMEOUT_MS, cv2.CAP_PROP_READ_TIMEOUT_MSEC, OPEN_TIMEOUT_MS]
    cap = cv2.VideoCapture(target, api, params)
    if not cap.isOpened():
        cap.release()
        raise TrackSourceError(f"cannot open {name} ({_backend_label(kind, api)})")
    used = cap.getBackendName()
    fps = float(cap.get(cv2.CAP_PROP_FPS))
    return Capture(cap, name, used, fps if np.isfinite(fps) and 0 < fps <= 1000 else DEFAULT_FPS)


class LatestFrame:
    """A reader thread that keeps only the newest frame of ``capture``; older unread frames are dropped.

    ``dropped`` counts from the first frame taken: what the thread replaced before tracking started (while
    the model loaded) is no frame the tracker missed."""

    def __init__(self, capture) -> None:
        self.capture = capture
        self.dropped = 0
        self.error: BaseException | None = None
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._ended = False
        self._taken = False
        self._quit = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sbmvtrack-capture", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        index = 0
        try:
            while not self._quit.is_set():
                ok, image = self.capture.read()  # OpenCV releases the GIL while it waits
                if not ok:
                    break
                frame = _now_frame(index, image)
                index += 1
                with self._cond:
                    self.dropped += self._frame is not None
                    self._frame = frame
                    self._cond.notify()
        except Exception as err:  # handed to the tracking thread, which raises it
            self.error = err
        finally:
            with self._cond:
                self._ended = True
                self._cond.notify()

    def get(self, stop: threading.Event | None = None) -> Frame | None:
        """The newest unread frame, waiting for one; None when the source ended or ``stop`` is set."""
        with self._cond:
            while self._frame is None and not self._ended:
                if stop is not None and stop.is_set():
                    return None
                self._cond.wait(_STOP_POLL_S)
            frame, self._frame = self._frame, None
            if frame is not None and not self._taken:
                self._taken, self.dropped = True, 0
        if frame is None and self.error is not None:
            raise self.error
        return frame

    def close(self, timeout: float = 2.0) -> bool:
        """Stop the reader; True when it ended (a read blocked in a driver may outlast ``timeout``)."""
        self._quit.set()
        self._thread.join(timeout)
        return not self._thread.is_alive()


class LiveSource:
    """Frames of an opened live capture under the ``latest`` or ``all`` policy (module docstring)."""

    live = True

    def __init__(self, capture: Capture, policy: str = "latest") -> None:
        if policy not in ("latest", "all"):
            raise ValueError(f"frame policy must be 'latest' or 'all', got '{policy}'")
        self.cap = capture
        self.policy = policy
        self.fps = capture.fps
        self.name = capture.name
        self._reader: LatestFrame | None = None

    @property
    def dropped(self) -> int:
        return self._reader.dropped if self._reader is not None else 0

    def where(self, index: int) -> str:
        return f"{self.name} frame {index}"

    def first_size(self) -> tuple[int, int]:
        """Read one frame to learn the frame size (the frame itself is not tracked)."""
        ok, image = self.cap.capture.read()
        if not ok or image is None:
            raise TrackSourceError(f"{self.name} opened ({self.cap.backend}) but gave no frame")
        return image.shape[1], image.shape[0]

    def start(self) -> None:
        """Start the latest-frame reader now (e.g. before a slow model load), so that the first frame
        tracked is fresh rather than one that waited in the camera's or the network's buffer."""
        if self.policy == "latest" and self._reader is None:
            self._reader = LatestFrame(self.cap.capture)

    def read(self, stop: threading.Event | None = None) -> Iterator[Frame]:
        """Frames until the source ends or ``stop`` is set; releases the capture at the end."""
        try:
            if self.policy == "latest":
                self.start()
                while (frame := self._reader.get(stop)) is not None:
                    yield frame
            else:
                index = 0
                while not (stop is not None and stop.is_set()):
                    ok, image = self.cap.capture.read()
                    if not ok:
                        break
                    yield _now_frame(index, image)
                    index += 1
        finally:
            self.close()

    def close(self) -> None:
        ended = self._reader.close() if self._reader is not None else True
        if ended:  # never release a capture that a blocked reader thread still reads
            self.cap.capture.release()


def open_source(text: str | os.PathLike, policy: str = "auto", backend: str = "auto") -> FileSource | LiveSource:
    """A file or folder source, or a live one (see the module docstring)."""
    if policy not in POLICIES:
        raise ValueError(f"frame policy must be one of {', '.join(POLICIES)}, got '{policy}'")
    text = os.fspath(text)
    if live_kind(text) is None:
        if policy == "latest":
            raise TrackSourceError(f"{text}: --frame-policy latest is for cameras and streams; a file keeps every "
                                   "frame")
        return open_file_source(text)
    return LiveSource(open_capture(text, backend), "all" if policy == "all" else "latest")
