"""Labels and decoding agree: a stand-in network that outputs the training labels of the true box makes
the online tracker return the true box.

The stand-in builds its score, offset and size maps with the training-label conventions (crop geometry
of data/processing.py, heatmap peak cell of losses/tracking.py, offset = c * grid - cell), from the
ground-truth box placed in the search crop the tracker cut. Any disagreement between those conventions
and the tracker's decoding (Hann window, argmax, offset convention, output stride, crop-to-image
mapping, clipping) moves the returned box away from the ground truth.
"""

import numpy as np
import pytest
import torch
from torch import nn

from sbmvtrack.data.processing import box_to_crop, crop_square
from sbmvtrack.foundation.config.schema import ModelConfig, TrackerConfig
from sbmvtrack.losses.tracking import heatmap_params, target_heatmap
from sbmvtrack.tracking.online import OnlineTracker

TEMPLATE, SEARCH, GRID = 64, 128, 8


class LabelNetwork(nn.Module):
    """Outputs the label maps of ``self.box`` (normalized x, y, w, h in the search crop)."""

    def __init__(self) -> None:
        super().__init__()
        self.box: torch.Tensor | None = None

    def forward(self, z1: torch.Tensor, z2: torch.Tensor, x: torch.Tensor) -> dict:
        box = self.box.view(1, 4).float()
        score = target_heatmap(box, GRID)
        centre = heatmap_params(box, GRID).center[0]
        c = (box[0, :2] + 0.5 * box[0, 2:]) * GRID
        offset = (c - centre.float()).view(1, 2, 1, 1).expand(1, 2, GRID, GRID)
        size = box[0, 2:].view(1, 2, 1, 1).expand(1, 2, GRID, GRID)
        return {"score_map": score, "size_map": size.contiguous(), "offset_map": offset.contiguous()}


def moving_boxes(n: int, width: int, height: int) -> np.ndarray:
    """A target that crosses the frame and ends touching the left border, growing and changing aspect."""
    t = np.linspace(0.0, 1.0, n)
    w = 20 + 14 * t
    h = 16 + 4 * np.sin(6 * t)
    x = (0.55 * width) * (1 - t) + 0.3  # ends 0.3 px from the left edge
    y = 0.5 * height + 0.35 * height * np.sin(3 * t) - 0.5 * h
    boxes = np.stack([x, y, w, h], axis=1)
    assert (boxes[:, 0] >= 0).all() and (boxes[:, 0] + boxes[:, 2] <= width).all()
    assert (boxes[:, 1] >= 0).all() and (boxes[:, 1] + boxes[:, 3] <= height).all()
    return boxes


@pytest.mark.parametrize("search_factor", [4.0, 5.0])  # the paper's, and one the tracker must read from the model
def test_tracker_returns_the_ground_truth_from_label_maps(search_factor):
    height, width, n = 240, 320, 60
    gt = moving_boxes(n, width, height)
    frame = np.zeros((height, width, 3), np.uint8)
    net = LabelNetwork()
    geometry = ModelConfig(template_size=TEMPLATE, search_size=SEARCH, search_factor=search_factor)
    tracker = OnlineTracker(net, TrackerConfig(), geometry, record_rates=False)
    tracker.init(frame, gt[0])
    errors = []
    for k in range(1, n):
        crop = crop_square(frame, tracker.state, geometry.search_factor, SEARCH)  # the crop track() will cut
        net.box = torch.from_numpy(box_to_crop(gt[k], crop.center, crop.resize_factor, SEARCH) / SEARCH)
        box, _ = tracker.track(frame)
        errors.append(np.abs(box - gt[k]).max())
    assert max(errors) < 0.5, f"largest deviation {max(errors):.3f} px at frame {int(np.argmax(errors)) + 1}"


def test_a_half_cell_offset_error_would_be_caught():
    """The same check fails when the decoder's cell convention is off by half a cell."""
    height, width = 240, 320
    gt = moving_boxes(10, width, height)
    frame = np.zeros((height, width, 3), np.uint8)

    class Shifted(LabelNetwork):
        def forward(self, z1, z2, x):
            out = super().forward(z1, z2, x)
            out["offset_map"] = out["offset_map"] + 0.5
            return out

    net = Shifted()
    geometry = ModelConfig(template_size=TEMPLATE, search_size=SEARCH)
    tracker = OnlineTracker(net, TrackerConfig(), geometry, record_rates=False)
    tracker.init(frame, gt[0])
    crop = crop_square(frame, tracker.state, geometry.search_factor, SEARCH)
    net.box = torch.from_numpy(box_to_crop(gt[1], crop.center, crop.resize_factor, SEARCH) / SEARCH)
    box, _ = tracker.track(frame)
    assert np.abs(box - gt[1]).max() > 0.5
