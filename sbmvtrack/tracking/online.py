"""The online tracker: ``init(frame, box)`` then ``track(frame) -> (box, score)`` per frame.

Inference settings (paper, "Inference settings"; OSTrack's public tracker for the rest):

- **Templates.** Z1 is the crop of the first frame at the given box (factor ``model.template_factor``,
  resized to ``model.template_size``) and is never replaced. Z2 starts as a copy of Z1. On every frame
  with ``frame_id % update_interval == 0`` (the init frame is frame 0) whose windowed peak score is
  strictly greater than ``update_threshold``, Z2 becomes the crop of that frame at the new box.
- **Search.** The search region is cropped around the previous box (factor ``model.search_factor``,
  resized to ``model.search_size``) with the shared crop geometry of :mod:`sbmvtrack.data.processing`,
  so that training labels and inference decoding agree exactly (training pairs read the same
  ``model.*`` sizes and factors).
- **Decoding.** The network's inference branch runs (``model.eval()``: deterministic RPM layout; no
  masked branch, TAP or projection head exist in the model). The score map is multiplied by a Hann
  window ``0.5 * (1 - cos(2*pi*k/(n+1)))``, k = 1..n (outer product; raised to
  ``tracker.window_power``, 1 in the paper), and the box is decoded at the
  argmax of the *windowed* map: ``cx = (ix + off_x)/W``, ``cy = (iy + off_y)/H``, ``w, h`` from the
  size map at that cell. It is mapped back to the image through the crop's centre and resize factor
  and clipped to the image.
- **Minimum box size** (``tracker.min_box_size``, default 2 px). OSTrack clips with a 10 px margin,
  which forces every box to be at least 10x10 px; on UAV benchmarks many targets are smaller than that
  (a 4x4 px target inside a 10x10 box has IoU 0.16 at best), so that floor alone costs success on tiny
  targets. A floor is still needed: a box that collapses to zero size makes the next search region
  collapse too (its side is ``ceil(sqrt(w*h) * factor)``). 2 px keeps the search region at least
  8 px wide while never inflating a real target. When the clipped box is thinner than the floor it is
  widened around its own centre and shifted back inside the image (for images narrower than the
  floor, to the full image width).
- **Scale damping** (``tracker.size_update_rate``, default 1.0 = OSTrack and the paper: the predicted
  size is taken as is). Below 1 the size moves only that fraction of the predicted change per frame
  (geometric interpolation, centre kept), as SiamFC-style trackers do; a model whose size branch is
  biased (e.g. a briefly trained one) otherwise grows or shrinks the box frame after frame, because each
  search crop is scaled by the previous estimate.
- **Hard cases.** Grayscale frames (HxW or HxWx1) are replicated to three channels and RGBA frames
  drop alpha; crops that leave the image (border targets, frames smaller than the crop) are zero
  padded; boxes that leave the image are clipped back into it.

``track`` returns the windowed peak as the score (the confidence the template update uses). After
each frame, ``last_rates`` holds every NI-LIF neuron's firing rate on the normalized 0..1 scale (from
:class:`sbmvtrack.energy.accounting.SpikeRecorder`), and ``template_updates`` / ``update_frames`` count the
Z2 replacements. The rates stay on the device as one tensor (``last_rate_vector``, names in
``rate_names``) until ``last_rates`` is read, which copies them in one transfer.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from sbmvtrack.data.processing import Crop, box_from_crop, crop_square, normalize_image
from sbmvtrack.energy.accounting import SpikeRecorder
from sbmvtrack.foundation.config.schema import ModelConfig, TrackerConfig
from sbmvtrack.models.head import decode_boxes


def hann_window(rows: int, cols: int, power: float = 1.0) -> np.ndarray:
    """Outer product of 1-D Hann windows ``0.5 * (1 - cos(2*pi*k/(n+1)))``, k = 1..n (no zero ends),
    raised to ``power`` (``tracker.window_power``)."""

    def hann(n: int) -> np.ndarray:
        k = np.arange(1, n + 1, dtype=np.float64)
        return 0.5 * (1.0 - np.cos(2.0 * math.pi * k / (n + 1)))

    return np.outer(hann(rows), hann(cols)) ** power


def window_score(score: torch.Tensor, cfg: TrackerConfig) -> torch.Tensor:
    """The score map as the tracker decodes it: times the Hann window (``tracker.hann_window``,
    ``tracker.window_power``), or as is."""
    if not cfg.hann_window:
        return score
    window = hann_window(*score.shape[-2:], cfg.window_power)
    return score * torch.from_numpy(window).to(score.device, score.dtype)


def as_rgb(frame: np.ndarray) -> np.ndarray:
    """HxWx3 uint8 view of an RGB, RGBA or grayscale (HxW, HxWx1) uint8 frame."""
    if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8:
        raise TypeError(f"frames must be uint8 numpy arrays, got {type(frame).__name__} "
                        f"{getattr(frame, 'dtype', '')}")
    if frame.ndim == 2:
        frame = frame[:, :, None]
    if frame.ndim != 3 or frame.shape[2] not in (1, 3, 4) or frame.shape[0] == 0 or frame.shape[1] == 0:
        raise ValueError(f"frames must be HxW, HxWx1, HxWx3 or HxWx4, got shape {frame.shape}")
    if frame.shape[2] == 1:
        return np.repeat(frame, 3, axis=2)
    return frame[:, :, :3]


def _clip_span(lo: float, hi: float, extent: float, min_size: float) -> tuple[float, float]:
    a, b = min(max(lo, 0.0), extent), min(max(hi, 0.0), extent)
    size = min(min_size, extent)
    if b - a < size:
        a = min(max(0.5 * (a + b) - 0.5 * size, 0.0), extent - size)
        b = a + size
    return a, b


def clip_box(box: np.ndarray, width: int, height: int, min_size: float) -> np.ndarray:
    """Intersect (x, y, w, h) with the image, then widen it to ``min_size`` inside the image if needed."""
    x1, x2 = _clip_span(float(box[0]), float(box[0] + box[2]), float(width), min_size)
    y1, y2 = _clip_span(float(box[1]), float(box[1] + box[3]), float(height), min_size)
    return np.array([x1, y1, x2 - x1, y2 - y1], dtype=np.float64)


def crop_box_to_image(pred: np.ndarray, crop: Crop, out_size: int) -> np.ndarray:
    """Normalized (cx, cy, w, h) in a search crop -> image (x, y, w, h), unclipped."""
    cx, cy, w, h = (float(v) * out_size for v in pred)
    corner_box = np.array([cx - 0.5 * w, cy - 0.5 * h, w, h])
    return box_from_crop(corner_box, crop.center, crop.resize_factor, out_size)


def damp_size(box: np.ndarray, previous: np.ndarray, rate: float) -> np.ndarray:
    """Keep ``box``'s centre; move its size from ``previous`` by ``rate`` of the change in log space."""
    if rate >= 1.0:
        return box
    wh = np.exp((1.0 - rate) * np.log(np.maximum(previous[2:], 1e-6)) + rate * np.log(np.maximum(box[2:], 1e-6)))
    centre = box[:2] + 0.5 * box[2:]
    return np.concatenate([centre - 0.5 * wh, wh])


class OnlineTracker:
    """Single-target tracker around an SBMVTrack network (see the module docstring)."""

    def __init__(self, model: nn.Module, tracker_cfg: TrackerConfig, model_cfg: ModelConfig,
                 device: str | torch.device = "cpu", record_rates: bool = True) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.cfg = tracker_cfg
        self.template_size, self.template_factor = model_cfg.template_size, model_cfg.template_factor
        self.search_size, self.search_factor = model_cfg.search_size, model_cfg.search_factor
        self.record_rates = record_rates
        self.state: np.ndarray | None = None
        self.frame_id = -1
        self.z1: torch.Tensor | None = None
        self.z2: torch.Tensor | None = None
        self.rate_names: list[str] = []
        self.last_rate_vector: torch.Tensor | None = None
        self.last_score = float("nan")
        self.template_updates = 0
        self.update_frames: list[int] = []

    @property
    def last_rates(self) -> dict[str, float]:
        """Firing rate of every neuron in the last tracked frame ({} before one, or without recording)."""
        if self.last_rate_vector is None:
            return {}
        return dict(zip(self.rate_names, self.last_rate_vector.tolist(), strict=True))

    def _template(self, frame: np.ndarray, box: np.ndarray) -> torch.Tensor:
        crop = crop_square(frame, box, self.template_factor, self.template_size)
        return torch.from_numpy(normalize_image(crop.image)).unsqueeze(0).to(self.device)

    def init(self, frame: np.ndarray, box: np.ndarray) -> None:
        """Start tracking the target at ``box`` (x, y, w, h in pixels) in ``frame`` (frame 0)."""
        box = np.asarray(box, dtype=np.float64).reshape(-1)
        if box.shape != (4,) or not np.isfinite(box).all() or box[2] <= 0 or box[3] <= 0:
            raise ValueError(f"init box must be a finite x, y, w, h with w, h > 0, got {box.tolist()}")
        frame = as_rgb(frame)
        self.z1 = self._template(frame, box)
        self.z2 = self.z1.clone()
        self.state = box.copy()
        self.frame_id = 0
        self.template_updates = 0
        self.update_frames = []
        self.last_rate_vector = None
        self.last_score = float("nan")


    @torch.inference_mode()
    def _forward(self, x: torch.Tensor) -> dict:
        # ``model`` may be a backend (tracking/backends.py); only the eager one runs PyTorch neurons.
        if not self.record_rates or not getattr(self.model, "records_rates", True):
            return self.model(self.z1, self.z2, x)
        with SpikeRecorder(getattr(self.model, "network", self.model)) as recorder:
            out = self.model(self.z1, self.z2, x)
        self.rate_names, self.last_rate_vector = recorder.rate_vector()
        return out

    def track(self, frame: np.ndarray) -> tuple[np.ndarray, float]:
        """Locate the target in the next frame; returns (x, y, w, h) and the windowed peak score."""
        if self.state is None:
            raise RuntimeError("OnlineTracker.track() called before init()")
        frame = as_rgb(frame)
        self.frame_id += 1
        crop = crop_square(frame, self.state, self.search_factor, self.search_size)
        x = torch.from_numpy(normalize_image(crop.image)).unsqueeze(0).to(self.device)
        out = self._forward(x)
        windowed = window_score(out["score_map"], self.cfg)
        pred = decode_boxes(windowed, out["size_map"], out["offset_map"])[0].double().cpu().numpy()
        score = float(windowed.max())
        box = damp_size(crop_box_to_image(pred, crop, self.search_size), self.state, self.cfg.size_update_rate)
        self.state = clip_box(box, frame.shape[1], frame.shape[0], self.cfg.min_box_size)
        self.last_score = score
        if self.frame_id % self.cfg.update_interval == 0 and score > self.cfg.update_threshold:
            self.z2 = self._template(frame, self.state)
            self.template_updates += 1
            self.update_frames.append(self.frame_id)
        return self.state.copy(), score
