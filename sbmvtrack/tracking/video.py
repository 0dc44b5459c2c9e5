"""`sbmvtrack track SOURCE --init x,y,w,h --checkpoint CKPT`: one target in a user's video or frame folder.

- **SOURCE** is a video file (anything ``cv2.VideoCapture`` decodes) or a folder of images
  (.jpg/.jpeg/.png/.bmp), sorted numerically ('2.jpg' before '10.jpg'). Frames are streamed, never
  all held in memory.
- **--init** is the target's box in the first frame, in pixels (0-based top-left corner, w, h > 0);
  it must lie inside the frame. The tracker is :class:`sbmvtrack.tracking.online.OnlineTracker`.
- **--results** gets one ``x,y,w,h`` line per frame (the first is the init box). Lines are appended
  to ``<results>.partial`` as frames are tracked and the file is renamed onto ``<results>`` when the
  source is done, so a stopped or failed run keeps every box tracked so far in the ``.partial`` file
  (and never leaves a short file under the final name). Without it the boxes go to stdout, a line
  per frame as it is tracked.
- **--out** gets an annotated video (mp4v; MJPG for .avi): the box, the windowed peak score and the
  frame's estimated energy, from that frame's firing rates through
  :func:`sbmvtrack.energy.estimate_energy`. The first frame only builds the templates (a crop, no
  forward pass), so it shows the init box and no energy. The video is written to a temp file and
  renamed when complete.

Bad input fails before the model is loaded, with exit code 2 and a message naming the source,
the file, or the box: a missing or undecodable source, an empty folder, an unreadable first frame,
a malformed or out-of-frame init box, an output path that cannot be written, a device that is not
there. A frame whose size differs from the first stops the run naming the frame. In a frame folder a
later frame that is truncated or cannot be decoded is skipped with a warning naming it (its box
repeats the previous one, so the results keep one line per file), and a gap in the frame numbers
(``1.jpg 2.jpg 4.jpg``) is reported before tracking starts.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from sbmvtrack.config import load_config
from sbmvtrack.data.datasets.textfiles import format_boxes, frame_number, list_images
from sbmvtrack.data.images import decode_bgr
from sbmvtrack.fileio import default_file_mode
from sbmvtrack.runtime import apply_policy

DEFAULT_FPS = 30.0


class TrackSourceError(ValueError):
    """The source, a frame or the init box is unusable; the message names which and why."""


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
# Sources
# ----------------------------------------------------------------------------------------------


@dataclass
class FrameSource:
    """RGB uint8 frames of a video file or an image folder, read one at a time."""

    path: Path
    fps: float
    frames: list[str] = field(default_factory=list)  # image files (folder sources only)

    def __iter__(self) -> Iterator[np.ndarray | None]:
        """RGB frames; None for a folder frame that is truncated or cannot be decoded (with a warning)."""
        return self._folder() if self.path.is_dir() else self._video()

    def _folder(self) -> Iterator[np.ndarray | None]:
        for i, name in enumerate(self.frames):
            image, why = decode_bgr(name)
            if image is None:
                if i == 0:
                    raise TrackSourceError(f"cannot read frame image ({why}): {name}; the first frame is needed "
                                           "to start")
                warnings.warn(f"skipping frame {name} ({why}); its box repeats the previous one", stacklevel=2)
                yield None
                continue
            yield cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def _video(self) -> Iterator[np.ndarray]:
        cap = cv2.VideoCapture(str(self.path))
        try:
            if not cap.isOpened():
                raise TrackSourceError(f"cannot open video: {self.path}")
            announced, read = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0
            while True:
                ok, image = cap.read()
                if not ok:
                    break
                read += 1
                yield cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
            if announced > read + 1:  # containers may count one frame more than they hold
                warnings.warn(f"{self.path}: decoded {read} frames of the {announced} the file announces (a "
                              "truncated or damaged video?)", stacklevel=2)
        finally:
            cap.release()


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


def open_source(source: str | os.PathLike) -> FrameSource:
    """Check that ``source`` exists and holds at least one decodable frame."""
    path = Path(source)
    if not path.exists():
        raise TrackSourceError(f"source not found: {path}")
    if path.is_dir():
        frames = list_images(path)
        if not frames:
            raise TrackSourceError(f"{path}: no .jpg/.jpeg/.png/.bmp frames in this folder")
        _warn_numbering_gaps(path, frames)
        return FrameSource(path, DEFAULT_FPS, frames)
    cap = cv2.VideoCapture(str(path))
    try:
        ok = cap.isOpened() and cap.read()[0]
        fps = float(cap.get(cv2.CAP_PROP_FPS)) if ok else 0.0
    finally:
        cap.release()
    if not ok:
        raise TrackSourceError(f"cannot read a frame from {path}: not a video file OpenCV can decode")
    return FrameSource(path, fps if np.isfinite(fps) and fps > 0 else DEFAULT_FPS)


# ----------------------------------------------------------------------------------------------
# Annotated video
# ----------------------------------------------------------------------------------------------


def annotate(frame_rgb: np.ndarray, box: np.ndarray, label: str) -> np.ndarray:
    """BGR copy of the frame with the box and a label strip at the top-left."""
    image = cv2.cvtColor(frame_rgb, cv2.COLOR_RGB2BGR)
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
        self.writer.release()
        os.replace(self.tmp, self.path)

    def discard(self) -> None:
        if getattr(self, "writer", None) is not None:
            self.writer.release()
        if os.path.exists(self.tmp):
            os.unlink(self.tmp)


class BoxStream:
    """Boxes written as they are tracked: to stdout, or appended to ``<path>.partial`` (flushed every
    frame) and renamed onto ``path`` by ``commit()``."""

    def __init__(self, path: str | os.PathLike | None) -> None:
        self.path = Path(path) if path else None
        self.partial = self.path.with_name(self.path.name + ".partial") if self.path else None
        self.count = 0
        self.file = None
        if self.partial is not None:
            self.partial.parent.mkdir(parents=True, exist_ok=True)
            self.file = open(self.partial, "w", encoding="utf-8")  # closed by commit() or close()

    def write(self, box: np.ndarray) -> None:
        line = format_boxes(np.asarray(box, dtype=np.float64).reshape(1, 4))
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
    seconds: float  # time spent in init + track (decoding and drawing excluded)


def track_source(tracker, source: FrameSource, init_box: np.ndarray, table, energy_args: tuple,
                 sink: VideoSink | None = None, stream: BoxStream | None = None) -> TrackResult:
    """Run ``tracker`` over every frame of ``source``; draws each frame into ``sink`` and writes each box
    to ``stream`` when given. A frame the source could not decode (None) keeps the previous box."""
    from sbmvtrack.energy import estimate_energy

    boxes, scores, energies, spent, size, shown = [], [], [], 0.0, None, None
    for i, frame in enumerate(source):
        if frame is None:  # skipped with a warning by the source
            box, score, mj = boxes[-1], float("nan"), 0.0
        else:
            if size is None:
                size = frame.shape[1], frame.shape[0]
                check_init_box(init_box, *size)
            elif (frame.shape[1], frame.shape[0]) != size:
                where = source.frames[i] if source.frames else f"{source.path} frame {i}"
                raise TrackSourceError(f"{where}: frame is {frame.shape[1]}x{frame.shape[0]}, the first frame is "
                                       f"{size[0]}x{size[1]}")
            start = time.perf_counter()
            if i == 0:
                tracker.init(frame, init_box)
                box, score, mj = np.asarray(init_box, dtype=np.float64), float("nan"), 0.0
            else:
                box, score = tracker.track(frame)
                # Backends other than eager record no firing rates, so no energy (NaN).
                mj = (estimate_energy(table, tracker.last_rates, *energy_args).energy_mj if tracker.last_rates
                      else np.nan)
            spent += time.perf_counter() - start
            shown = frame
        boxes.append(box)
        scores.append(score)
        energies.append(mj)
        if stream is not None:
            stream.write(box)
        if sink is not None:
            label = (f"#{i} init" if i == 0 else f"#{i}  unreadable frame, box held" if frame is None
                     else f"#{i}  score {score:.2f}  {mj:.3f} mJ")
            sink.write(annotate(shown, box, label))
    if not boxes:
        raise TrackSourceError(f"{source.path}: no frames could be read")
    return TrackResult(np.asarray(boxes), np.asarray(scores), np.asarray(energies), spent)


def _first_frame_size(source: FrameSource) -> tuple[int, int]:
    frames = iter(source)
    try:
        frame = next(frames)  # a folder's unreadable first frame raises; it is never None
    except StopIteration as err:
        raise TrackSourceError(f"{source.path}: no frames could be read") from err
    finally:
        frames.close()  # releases the video capture now
    return frame.shape[1], frame.shape[0]


def _resolve_device(name: str) -> str:
    import torch  # only now: the thread policy is set before torch loads (sbmvtrack.runtime)

    return ("cuda" if torch.cuda.is_available() else "cpu") if name == "auto" else name


def cmd_track(args: argparse.Namespace) -> int:
    from sbmvtrack.accounting import layer_table
    from sbmvtrack.checkpoint import load_inference_model
    from sbmvtrack.preflight import PreflightError, check_device, check_output_file
    from sbmvtrack.tracking.backends import build_backend
    from sbmvtrack.tracking.online import OnlineTracker

    device = _resolve_device(check_device(getattr(args, "device", "cpu")))
    outputs = [(p, o) for p, o in ((args.results, "--results"), (args.out, "--out")) if p]
    for path, option in outputs:
        check_output_file(path, option)
    if len({Path(p).resolve() for p, _ in outputs}) < len(outputs):
        raise PreflightError(f"--results and --out name the same file: {args.results}")
    init_box = parse_box(args.init)
    source = open_source(args.source)
    size = _first_frame_size(source)
    check_init_box(init_box, *size)  # fail before the (slow) model load
    if getattr(args, "thread_policy", None) is None:  # not called through the CLI entry
        apply_policy(args.threads)
    cfg = load_config(args.config) if args.config else None
    model, cfg = load_inference_model(args.checkpoint, cfg, map_location=device)
    backend = build_backend(model, getattr(args, "backend", "eager"), getattr(args, "precision", "fp32"))
    if backend.name != "eager":
        print(f"backend {backend.name} ({backend.precision}) built in {backend.setup_s:.1f} s (compile / export; "
              "not in the FPS below)", file=sys.stderr)
    tracker = OnlineTracker(backend, cfg.tracker, cfg.model, device=device, record_rates=True)
    energy_args = (cfg.energy.e_mac_pj, cfg.energy.e_ac_pj, cfg.model.neuron_levels, cfg.model.timesteps)
    sink = VideoSink(args.out, args.fps or source.fps, size) if args.out else None
    stream = BoxStream(args.results)
    try:
        result = track_source(tracker, source, init_box, layer_table(model), energy_args, sink, stream)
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
    _summary(args, result, size)
    return 0


def _summary(args: argparse.Namespace, result: TrackResult, size: tuple[int, int]) -> None:
    n = len(result.boxes)
    # frames skipped as unreadable have no pass; backends other than eager record no rates (NaN)
    tracked = result.energy_mj[1:][np.isfinite(result.scores[1:])]
    energy = f", mean {tracked.mean():.3f} mJ/frame (estimated)" if len(tracked) and np.isfinite(tracked).all() else ""
    wrote = [p for p in (args.results, args.out) if p]
    print(f"tracked {n} frames ({size[0]}x{size[1]}) of {args.source} at {n / max(result.seconds, 1e-9):.1f} FPS"
          f"{energy}" + (f"; wrote {', '.join(wrote)}" if wrote else ""), file=sys.stderr)
