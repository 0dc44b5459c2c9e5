"""One-step diagnostics: the tracker searched around the previous frame's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.evaluation.diagnostics import one_step_tracking


@pytest.fixture(scope="module")
def test_split(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    generate_synthetic(out, BenchmarkPlan(n_train=0, n_test=2, seed=3, test_frames=14), workers=1)
    return list(build_dataset("synthetic", out / "test"))


def _iou(a, b):
    w = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    return w * h / (a[2] * a[3] + b[2] * b[3] - w * h)


def test_one_step_counts_frames_and_scores_staying_put_from_the_ground_truth(tiny_checkpoint, test_split):
    cfg, model, _ = tiny_checkpoint
    result = one_step_tracking(model, cfg, test_split, stride=3)
    pairs = [(s.boxes[k - 1], s.boxes[k]) for s in test_split for k in range(1, len(s), 3)
             if np.isfinite(s.boxes[k]).all() and np.isfinite(s.boxes[k - 1]).all()
             and min(s.boxes[k][2:]) > 0 and min(s.boxes[k - 1][2:]) > 0]
    assert result.frames == len(pairs) > 4
    assert result.stay_iou == pytest.approx(np.mean([_iou(p, g) for p, g in pairs]), abs=1e-9)
    assert 0.0 < result.stay_iou < 1.0  # the targets move
    assert 0.0 <= result.iou <= 1.0 and 0.0 <= result.centre_hits <= 1.0
    assert set(result.to_dict()) == {"iou", "centre_hits", "stay_iou", "stay_centre_hits", "frames"}


def test_one_step_needs_a_visible_pair(tiny_checkpoint, test_split):
    cfg, model, _ = tiny_checkpoint
    with pytest.raises(ValueError, match="no pair of visible frames"):
        one_step_tracking(model, cfg, [], stride=3)
