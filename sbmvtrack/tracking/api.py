"""The Python API: one tracker object for scripts, ``sbmvtrack track`` and ``sbmvtrack test``.

```python
from sbmvtrack import Tracker
tracker = Tracker.from_checkpoint("model.pt", backend="compile", threads=2)
tracker = Tracker.from_pretrained()   # or: the weights this package ships (sbmvtrack_release)
tracker.init(frame, (x, y, w, h))
result = tracker.update(frame)   # result.box, result.score, result.ok
```

- **Frames** are ``uint8`` numpy arrays, BGR by default (as ``cv2.VideoCapture`` gives them);
  ``color="rgb"`` takes RGB. Grayscale (HxW, HxWx1) and 4-channel (BGRA / RGBA, alpha dropped)
  frames are accepted too.
- **Boxes** are ``(x, y, w, h)`` in pixels, 0-based top-left corner.
- **Score** is the windowed peak of the network's score map (the confidence the template update
  reads, see :mod:`sbmvtrack.tracking.online`). ``ok`` is ``score >= threshold``; the default
  threshold is :data:`OK_THRESHOLD` (0.3), a heuristic: below it the peak is too weak to tell the
  target from the background, so the box is a guess. The box is returned either way.
- :class:`OpenCVTracker` has OpenCV's tracker signatures (``init(frame, box) -> None``,
  ``update(frame) -> (bool, (int, int, int, int))``), so it replaces ``cv2.TrackerCSRT_create()``.

``threads`` sets torch's and OpenCV's intra-op threads for the whole process (capped by the cores
this process may run on).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.runtime import ThreadPolicy, set_threads
from sbmvtrack.models.pretrained import DEFAULT_TRACKER, pretrained_path
from sbmvtrack.tracking.online import OnlineTracker

OK_THRESHOLD = 0.3
COLORS = ("bgr", "rgb")
BoxLike = Sequence[float] | np.ndarray
# BGR -> RGB by channel count; a pure channel swap, so the crop the tracker sees does not change.
_TO_RGB = {3: cv2.COLOR_BGR2RGB, 4: cv2.COLOR_BGRA2RGB}


@dataclass(frozen=True)
class TrackerResult:
    """One frame's answer: the box (x, y, w, h), the windowed peak score, and ``score >= threshold``."""

    box: tuple[float, float, float, float]
    score: float
    ok: bool


def resolve_device(name: str) -> str:
    """'auto' -> 'cuda' when available, else 'cpu'; any other name unchanged."""
    return ("cuda" if torch.cuda.is_available() else "cpu") if name == "auto" else name


class Tracker:
    """Single-target tracker for BGR (or RGB) frames; wraps :class:`OnlineTracker` around a backend."""

    def __init__(self, online: OnlineTracker, color: str = "bgr", threshold: float = OK_THRESHOLD,
                 config: Config | None = None, network: torch.nn.Module | None = None) -> None:
        if color not in COLORS:
            raise ValueError(f"color must be one of {', '.join(COLORS)}, got '{color}'")
        self.online = online
        self.color = color
        self.threshold = float(threshold)
        self.config = config  # what from_checkpoint loaded: the resolved config, the unfused network
        self.network = network

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, backend: str = "eager", threads: int | None = None,
                        color: str = "bgr", *, device: str = "cpu", precision: str = "fp32",
                        config: Config | str | os.PathLike | None = None, threshold: float = OK_THRESHOLD,
                        record_rates: bool = False, thread_policy: ThreadPolicy | None = None) -> Tracker:
        """Load a training or inference checkpoint (or a run folder) and build ``backend`` on it.

        ``config``: a Config or a YAML path (default: the one stored in the checkpoint).
        ``record_rates``: keep every neuron's firing rate per frame (eager backend only; costs time).
        ``threads``: torch and OpenCV threads of this process (clamped to its cores); ``thread_policy``: the
        command line's policy (:func:`sbmvtrack.foundation.runtime.apply_policy`), under which the backend build
        measures the count where the policy leaves it open.
        """
        from sbmvtrack.models.checkpoint import load_inference_model
        from sbmvtrack.tracking.backends import build_backend

        if threads is not None:
            set_threads(int(threads))
        cfg = load_config(config) if isinstance(config, (str, os.PathLike)) else config
        device = resolve_device(device)
        model, cfg = load_inference_model(path, cfg, map_location=device)
        net = build_backend(model, backend, precision, policy=thread_policy)
        online = OnlineTracker(net, cfg.tracker, cfg.model, device=device, record_rates=record_rates)
        return cls(online, color, threshold, cfg, model)

    @classmethod
    def from_pretrained(cls, name: str = DEFAULT_TRACKER, **kwargs) -> Tracker:
        """The weights this package ships for ``name``, their pinned sha256 checked, through
        :meth:`from_checkpoint` (same keyword arguments)."""
        return cls.from_checkpoint(pretrained_path(name), **kwargs)

    def _rgb(self, frame: np.ndarray) -> np.ndarray:
        if self.color == "bgr" and isinstance(frame, np.ndarray) and frame.ndim == 3 and frame.shape[2] in _TO_RGB:
            return cv2.cvtColor(frame, _TO_RGB[frame.shape[2]])
        return frame  # RGB, or grayscale: OnlineTracker checks and replicates it

    def init(self, frame: np.ndarray, box: BoxLike) -> None:
        """Start on the target at ``box`` (x, y, w, h in pixels) in ``frame``; calling it again restarts."""
        self.online.init(self._rgb(frame), np.asarray(box, dtype=np.float64))

    def update(self, frame: np.ndarray) -> TrackerResult:
        """Locate the target in the next frame."""
        if self.online.state is None:
            raise RuntimeError("Tracker.update() called before Tracker.init(frame, box)")
        box, score = self.online.track(self._rgb(frame))
        return TrackerResult(tuple(float(v) for v in box), score, bool(score >= self.threshold))

    @property
    def backend_name(self) -> str:
        return getattr(self.online.model, "name", "eager")

    @property
    def last_rates(self) -> dict[str, float]:
        """Firing rate of every neuron in the last frame ({} without ``record_rates`` or off eager)."""
        return self.online.last_rates

    @property
    def last_rate_vector(self) -> torch.Tensor | None:
        return self.online.last_rate_vector

    @property
    def rate_names(self) -> list[str]:
        return self.online.rate_names

    @property
    def template_updates(self) -> int:
        return self.online.template_updates


class OpenCVTracker:
    """OpenCV's tracker interface over :class:`Tracker`: a drop-in for ``cv2.TrackerCSRT_create()``.

    ``init(frame, box)`` returns None and ``update(frame)`` returns ``(ok, (x, y, w, h))`` with a
    Python bool and int pixels, as OpenCV's trackers do (the float box is in ``last_result``). The box is
    the tracker's estimate even when ``ok`` is False.
    """

    def __init__(self, tracker: Tracker) -> None:
        self.tracker = tracker
        self.last_result: TrackerResult | None = None

    @classmethod
    def from_checkpoint(cls, path: str | os.PathLike, **kwargs) -> OpenCVTracker:
        """``Tracker.from_checkpoint(path, **kwargs)`` behind OpenCV's signatures (BGR frames by default)."""
        return cls(Tracker.from_checkpoint(path, **kwargs))

    def init(self, image: np.ndarray, boundingBox: BoxLike) -> None:
        self.tracker.init(image, boundingBox)
        self.last_result = None

    def update(self, image: np.ndarray) -> tuple[bool, tuple[int, int, int, int]]:
        result = self.tracker.update(image)
        self.last_result = result
        x, y, w, h = result.box
        return result.ok, (int(round(x)), int(round(y)), int(round(w)), int(round(h)))
