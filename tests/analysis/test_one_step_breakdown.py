"""benchmarks/one_step_breakdown.py splits the one-step gain over staying put into jumps and box errors."""

from __future__ import annotations

import numpy as np
import pytest

from sbmvtrack.evaluation.diagnostics import OneStepPairs


def _pairs() -> OneStepPairs:
    gt = np.array([[100.0, 100, 20, 20]] * 6)
    stay = gt + [2.0, 0, 0, 0]  # every stay box holds the centre
    pred = gt.copy()
    pred[0] += [60, 0, 0, 0]  # a jump to something else
    pred[1] += [0, 0, 20, 20]  # the centre held, the box twice as wide and tall
    pred[3] += [40, 40, 0, 0]  # another jump
    score = np.array([0.1, 0.5, 0.6, 0.2, 0.7, 0.8])  # the jumps (pairs 0 and 3) have the low peaks
    return OneStepPairs(pred, gt, stay, np.array([0, 0, 0, 1, 1, 1]), score)


def test_the_gain_splits_into_jumps_and_boxes(benchmark_script):
    attributes = [{"FOC": True, "SV": True}, {"FOC": False, "SV": True}]
    bd = benchmark_script("one_step_breakdown").breakdown(_pairs(), attributes)
    pred_iou, stay_iou = _pairs().ious()
    gains = pred_iou - stay_iou
    assert bd["all"]["pairs"] == 6 and bd["all"]["gain"] == pytest.approx(gains.mean(), abs=1e-4)
    assert bd["jumps"]["share"] == pytest.approx(2 / 6, abs=1e-4)
    assert bd["jumps"]["gain_from_jumps"] == pytest.approx((gains[0] + gains[3]) / 6, abs=1e-4)
    # every stay box holds the centre here, so jumps and boxes are all the pairs
    assert bd["jumps"]["gain_from_jumps"] + bd["boxes"]["gain_from_boxes"] == pytest.approx(bd["all"]["gain"], abs=2e-4)
    assert bd["boxes"]["log_area_ratio"] == pytest.approx(np.log(4) / 4, abs=1e-4)  # one box of four is 4x the area
    assert set(bd["by_attribute"]) == {"FOC"}  # SV flags both sequences: nothing to compare it with
    assert bd["by_attribute"]["FOC"]["with"]["pairs"] == 3
    assert sum(t["pairs"] for t in bd["by_motion_stay_iou"]) == 6
    assert bd["confidence"]["jumps"] == pytest.approx([0.125, 0.15, 0.175])
    assert bd["confidence"]["others"][1] == pytest.approx(0.65)
    low = bd["by_confidence"][0]  # the two lowest peaks: both jumps
    assert low["pairs"] == 2 and low["to"] == pytest.approx(0.2)
    assert low["gain"] == pytest.approx((gains[0] + gains[3]) / 2, abs=1e-4)
