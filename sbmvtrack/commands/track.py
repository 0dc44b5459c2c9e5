"""`sbmvtrack track SOURCE --init x,y,w,h [--checkpoint CKPT]`: one target in a video, a frame folder, a
camera or a stream; without ``--checkpoint``, with the weights this package ships (``sbmvtrack_release``).

- **SOURCE** is a video file (anything ``cv2.VideoCapture`` decodes) or a folder of images
  (.jpg/.jpeg/.png/.bmp), sorted numerically ('2.jpg' before '10.jpg'); or a live source: a camera
  index (``0``), a device path (``/dev/video0``), an ``rtsp://`` / ``http(s)://`` (and rtmp, udp,
  tcp, srt) URL, or a GStreamer pipeline string (see :mod:`sbmvtrack.tracking.sources`). Frames are
  streamed, never all held in memory. Files keep every frame. Live sources default to the *latest*
  frame policy (``--frame-policy latest``: a reader thread keeps only the newest frame, the others are
  dropped and counted, so latency stays bounded when the tracker is slower than the camera);
  ``--frame-policy all`` reads them in turn instead. ``--capture-backend`` picks OpenCV's capture
  backend (default: OpenCV's choice; FFMPEG for URLs, GSTREAMER for pipelines).
- **--init** is the target's box in the first frame, in pixels (0-based top-left corner, w, h > 0);
  it must lie inside the frame. On a live source it applies to the first frame read after the model
  is loaded. The tracker is :class:`sbmvtrack.tracking.api.Tracker`, the class of the Python API.
- **--results** gets one line per frame (the first is the init box): ``x,y,w,h`` text, or with a
  ``.jsonl`` / ``.ndjson`` name (or ``-`` for stdout) one JSON object per frame::

      {"frame": 12, "time": 1766071234.125, "box": [x, y, w, h], "score": 0.83, "ok": true,
       "latency_ms": 41.2, "dropped": 3}

  ``frame`` is the source's frame number (gaps are dropped frames), ``time`` the capture timestamp
  (Unix seconds, when the frame was read), ``latency_ms`` capture to box, ``dropped`` the frames
  dropped so far; ``ok`` is ``score >= Tracker.threshold``; on the init frame ``score`` is null and
  ``ok`` true, on an unreadable folder frame (box held) ``score`` and ``latency_ms`` are null and ``ok``
  false. Lines are flushed one by one into ``<results>.partial``, which is
  renamed onto ``<results>`` when the run ends (the source ends, ``--max-frames`` is reached, or a
  first Ctrl-C / SIGTERM stops it), so a crashed or killed run keeps every line written so far in the
  ``.partial`` file and never leaves a short file under the final name. Without ``--results`` the
  boxes go to stdout as ``x,y,w,h`` lines.
- **--out** gets an annotated video (mp4v; MJPG for .avi): the box, the windowed peak score and the
  frame's estimated energy, from that frame's firing rates through
  :func:`sbmvtrack.energy.formula.estimate_energy`. The first frame only builds the templates (a crop, no
  forward pass), so it shows the init box and no energy. The video is written to a temp file and
  renamed when complete (also after a Ctrl-C / SIGTERM stop, so it is playable).
- **Stopping.** The first SIGINT or SIGTERM ends the run after the current frame; results and video are
  finished as at the end of the source, and the exit status is 0. A second one interrupts at once (exit
  130, the ``.partial`` file is kept). At the end the FPS, the latency p50 / p95 / max and the number of
  dropped frames are printed.

Bad input fails before the model is loaded, with exit code 2 and a message naming the source,
the file, or the box: a missing or undecodable source, a camera or URL that cannot be opened (with
the capture backend), an empty folder, an unreadable first frame, a malformed or out-of-frame init
box, an output path that cannot be written, a device that is not there. A frame whose size differs
from the first stops the run naming the frame. In a frame folder a later frame that is truncated or
cannot be decoded is skipped with a warning naming it (its box repeats the previous one, so the results
keep one line per file), and a gap in the frame numbers (``1.jpg 2.jpg 4.jpg``) is reported before
tracking starts.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sbmvtrack.foundation.config.loading import load_config, with_overrides
from sbmvtrack.foundation.preflight import PreflightError, check_device, check_output_file
from sbmvtrack.foundation.runtime import ThreadPolicy, apply_policy
from sbmvtrack.tracking.sources import FileSource, LiveSource, open_source
from sbmvtrack.tracking.video import STDOUT, TrackOutputs, TrackResult, check_init_box, parse_box, track_to_outputs

if TYPE_CHECKING:  # the API module loads torch, which the command imports only once the checks passed
    from sbmvtrack.tracking.api import Tracker


@dataclass(frozen=True)
class TrackOptions:
    source: str  # video file, frame folder, camera index, device, URL or GStreamer pipeline
    init: str  # "x,y,w,h" of the target in the first frame
    checkpoint: Path | None = None  # default: the shipped release weights (sbmvtrack/models/pretrained.py)
    config: Path | None = None  # default: the one stored in the checkpoint
    overrides: list[str] = field(default_factory=list)  # --set KEY=VALUE on that config (tracker.*, ...)
    out: Path | None = None  # annotated video
    results: str | None = None  # box file, .jsonl file, or "-" (stdout)
    max_frames: int | None = None
    frame_policy: str = "auto"  # live sources: latest / all
    capture_backend: str = "auto"
    threads: int | None = None
    fps: float | None = None  # output video frame rate (default: the source's)
    device: str = "cpu"
    backend: str = "eager"
    precision: str = "fp32"
    energy: bool = True  # record every neuron's firing rate for the per-frame energy estimate (eager only)
    thread_policy: ThreadPolicy | None = None  # set by the command line's entry before torch loads


def track(opts: TrackOptions) -> int:
    """Every check that needs no model runs before the (slow) model load."""
    from sbmvtrack.tracking.api import resolve_device  # torch

    device = resolve_device(check_device(opts.device))
    _check_outputs(opts)
    init_box = parse_box(opts.init)
    source = open_source(opts.source, opts.frame_policy, opts.capture_backend)
    try:
        size = source.first_size()
        check_init_box(init_box, *size)
        if isinstance(source, LiveSource):
            source.start()  # the reader drains the camera while the model loads
        tracker = _build_tracker(opts, device)
        result = track_to_outputs(tracker, source, init_box, size,
                                  TrackOutputs(opts.out, opts.results, opts.fps, opts.max_frames))
    finally:
        if isinstance(source, LiveSource):
            source.close()
    _print_summary(opts, source, result, size)
    return 0


def _check_outputs(opts: TrackOptions) -> None:
    results = None if opts.results in (None, STDOUT) else opts.results
    outputs = [(p, o) for p, o in ((results, "--results"), (opts.out, "--out")) if p]
    for path, option in outputs:
        check_output_file(path, option)
    if len({Path(p).resolve() for p, _ in outputs}) < len(outputs):
        raise PreflightError(f"--results and --out name the same file: {opts.results}")


def _build_tracker(opts: TrackOptions, device: str) -> Tracker:
    from sbmvtrack.models.checkpoint import checkpoint_config
    from sbmvtrack.models.pretrained import DEFAULT_TRACKER, pretrained_path
    from sbmvtrack.tracking.api import Tracker  # torch

    policy = opts.thread_policy or apply_policy(opts.threads)  # apply: not called through the command line
    if opts.checkpoint is None:
        print(f"weights: the shipped {DEFAULT_TRACKER} (no --checkpoint given)", file=sys.stderr)
    path = pretrained_path(DEFAULT_TRACKER) if opts.checkpoint is None else opts.checkpoint  # the pin checked
    cfg = load_config(opts.config, opts.overrides) if opts.config else None
    if cfg is None and opts.overrides:
        cfg = with_overrides(checkpoint_config(path), opts.overrides, f"{path} + --set")
    tracker = Tracker.from_checkpoint(path, backend=opts.backend, device=device, precision=opts.precision,
                                      config=cfg, record_rates=opts.energy, thread_policy=policy)
    backend = tracker.online.model
    if backend.name != "eager":
        print(f"backend {backend.name} ({backend.precision}) built in {backend.setup_s:.1f} s (compile / export; "
              "not in the FPS below)", file=sys.stderr)
    return tracker


def latency_summary(latency_ms: np.ndarray) -> str:
    """'latency p50 A ms, p95 B ms, max C ms' over the tracked frames (the init frame excluded)."""
    tracked = latency_ms[1:][np.isfinite(latency_ms[1:])]
    if not len(tracked):
        return "no tracked frame to time"
    p50, p95 = np.percentile(tracked, [50, 95])
    return f"latency p50 {p50:.1f} ms, p95 {p95:.1f} ms, max {tracked.max():.1f} ms (capture to box)"


def _print_summary(opts: TrackOptions, source: FileSource | LiveSource, result: TrackResult,
                   size: tuple[int, int]) -> None:
    n = len(result.boxes)
    # frames skipped as unreadable have no pass; backends other than eager record no rates (NaN)
    tracked = result.energy_mj[1:][np.isfinite(result.scores[1:])]
    energy = f", mean {tracked.mean():.3f} mJ/frame (estimated)" if len(tracked) and np.isfinite(tracked).all() else ""
    wrote = [str(p) for p in (opts.results, opts.out) if p and p != STDOUT]
    stopped = f"stopped by {result.stopped_by}; " if result.stopped_by else ""
    print(f"{stopped}tracked {n} frames ({size[0]}x{size[1]}) of {source.name} at "
          f"{n / max(result.seconds, 1e-9):.1f} FPS{energy}" + (f"; wrote {', '.join(wrote)}" if wrote else ""),
          file=sys.stderr)
    dropped = (f"{result.dropped} frames dropped (latest-frame policy)" if getattr(source, "policy", "") == "latest"
               else "every frame read in turn, none dropped")
    print(f"{n / max(result.wall_s, 1e-9):.1f} FPS wall clock; {latency_summary(result.latency_ms)}; {dropped}",
          file=sys.stderr)
