"""One-step diagnostics: the tracker searched around the previous frame's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.evaluation.diagnostics import clustered_se, one_step_pairs, one_step_tracking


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
    assert set(result.to_dict()) == {"iou", "centre_hits", "stay_iou", "stay_centre_hits", "frames", "gain_se"}
    assert 0.0 < result.gain_se < 1.0  # two sequences: a clustered standard error exists
    pairs = one_step_pairs(model, cfg, test_split, stride=3)
    assert pairs.summary() == result and len(pairs.score) == result.frames
    assert np.all((pairs.score >= 0.0) & (pairs.score <= 1.0))  # the windowed peak of a sigmoid map
    alone = one_step_tracking(model, cfg, test_split[:1], stride=3).to_dict()
    assert alone["gain_se"] is None  # one sequence: no standard error, and no NaN in the JSON


def test_clustered_se_is_the_plain_standard_error_for_independent_values_and_larger_for_clusters():
    rng = np.random.default_rng(0)
    x = rng.normal(size=12)
    assert clustered_se(x, np.arange(12)) == pytest.approx(x.std(ddof=1) / np.sqrt(12))
    # by hand: groups {0,1}, {2,3}; mean 2.5, deviation sums -2 and +2
    assert clustered_se(np.array([1.0, 2.0, 3.0, 4.0]), np.array([0, 0, 1, 1])) == pytest.approx(np.sqrt(8 * 2) / 4)
    same = np.repeat(rng.normal(size=4), 3)  # each value three times: no new information within a group
    assert clustered_se(same, np.repeat(np.arange(4), 3)) > clustered_se(same, np.arange(12))
    assert np.isnan(clustered_se(x, np.zeros(12)))


def test_one_step_needs_a_visible_pair(tiny_checkpoint, test_split):
    cfg, model, _ = tiny_checkpoint
    with pytest.raises(ValueError, match="no pair of visible frames"):
        one_step_tracking(model, cfg, [], stride=3)
