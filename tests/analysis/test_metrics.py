"""OPE metrics on hand-computed cases (IoU, centres, thresholds, first frame, invalid-GT conventions)."""

import math

import numpy as np
import pytest

from sbmvtrack.analysis.metrics import (
    IOU_THRESHOLDS,
    NORM_PRECISION_THRESHOLDS,
    PRECISION_THRESHOLDS,
    center_error,
    centers,
    evaluate_sequence,
    iou,
    paired_difference,
    summarize,
    valid_gt,
)

NAN4 = [np.nan] * 4


def test_thresholds_are_the_toolkit_grids():
    assert len(IOU_THRESHOLDS) == 21 and IOU_THRESHOLDS[1] == 0.05 and IOU_THRESHOLDS[-1] == 1.0
    assert 20.0 in PRECISION_THRESHOLDS and 0.2 in NORM_PRECISION_THRESHOLDS


def test_iou_of_continuous_boxes():
    gt = np.array([[0, 0, 10, 10]] * 4, float)
    pred = np.array([[0, 0, 10, 10], [5, 0, 10, 10], [10, 0, 10, 10], [2, 2, 4, 4]], float)
    np.testing.assert_allclose(iou(pred, gt), [1.0, 50 / 150, 0.0, 16 / 100])


def test_centre_is_x_plus_w_minus_1_over_2():
    np.testing.assert_allclose(centers(np.array([[0, 0, 10, 20]], float)), [[4.5, 9.5]])
    # centres differ by (3, 4) -> 5 px even though the sizes differ (w - 1 convention on both)
    err = center_error(np.array([[3, 4, 10, 10]], float), np.array([[0, 0, 10, 10]], float))
    np.testing.assert_allclose(err, [5.0])
    norm = center_error(np.array([[1, 2, 10, 20]], float), np.array([[0, 0, 10, 20]], float), normalized=True)
    np.testing.assert_allclose(norm, [math.hypot(0.1, 0.1)])


def test_success_counts_iou_strictly_greater_and_first_frame_is_gt():
    gt = np.array([[0, 0, 10, 10], [0, 0, 10, 10]], float)
    # frame 0 is garbage but must be replaced by the GT (IoU 1); frame 1 has IoU exactly 0.5
    pred = np.array([[500, 500, 1, 1], [0, 0, 10, 5]], float)
    s = evaluate_sequence(pred, gt)
    expected = np.where(IOU_THRESHOLDS < 0.5, 1.0, 0.5)
    expected[-1] = 0.0  # IoU 1 is not > 1
    np.testing.assert_allclose(s.success_curve, expected)
    assert s.success_auc == pytest.approx(15 / 21)
    assert s.n_frames == 2 and s.n_counted == 2


def test_precision_at_20_px_is_inclusive_and_normalized_at_0_2():
    gt = np.array([[0, 0, 10, 20]] * 4, float)
    pred = np.array([
        [0, 0, 10, 20],  # frame 0 (GT)
        [12, 16, 10, 20],  # CLE = 20 exactly: a hit
        [12.01, 16, 10, 20],  # just above 20: a miss
        [1, 2, 10, 20],  # normalized error hypot(0.1, 0.1) = 0.141: a hit at 0.2
    ], float)
    s = evaluate_sequence(pred, gt)
    assert s.precision == pytest.approx(3 / 4)
    # normalized errors: 0, hypot(1.2, 0.8)=1.44, ~1.44, 0.141 -> 2 of 4 within 0.2
    assert s.norm_precision == pytest.approx(2 / 4)


def test_valid_gt_flags_nan_and_zero_size():
    gt = np.array([[0, 0, 5, 5], NAN4, [1, 1, 0, 5], [1, 1, 5, -1]], float)
    assert valid_gt(gt).tolist() == [True, False, False, False]


def _invalid_case():
    # frame 0: init; frame 1: perfect; frame 2: NaN GT; frame 3: zero-width GT; frame 4: IoU 1/3, CLE 5
    gt = np.array([[0, 0, 10, 10], [20, 20, 10, 10], NAN4, [30, 30, 0, 10], [40, 40, 10, 10]], float)
    pred = np.array([[0, 0, 10, 10], [20, 20, 10, 10], [1, 1, 5, 5], [30, 30, 4, 10], [45, 40, 10, 10]], float)
    return pred, gt


def test_ostrack_convention_counts_invalid_frames_as_success_misses():
    pred, gt = _invalid_case()
    s = evaluate_sequence(pred, gt, "ostrack", uav_tag=False)
    # success: frames 0, 1 hit every theta < 1; frame 4 hits theta < 1/3 (0..0.30: 7 thresholds)
    expected = np.where(IOU_THRESHOLDS < 1 / 3, 3 / 5, 2 / 5)
    expected[-1] = 0.0
    np.testing.assert_allclose(s.success_curve, expected)
    assert s.n_counted == 5
    assert s.precision == pytest.approx(3 / 5)  # invalid frames: misses without the uav tag
    assert s.norm_precision == pytest.approx(4 / 5)  # invalid frames: hits (pytracking sets -1); frame 4: 0.5 miss
    tagged = evaluate_sequence(pred, gt, "ostrack", uav_tag=True)
    assert tagged.precision == pytest.approx(5 / 5)  # uav tag: invalid frames count as precision hits
    np.testing.assert_allclose(tagged.success_curve, expected)


def test_exclude_invalid_convention_drops_invalid_frames():
    pred, gt = _invalid_case()
    s = evaluate_sequence(pred, gt, "exclude-invalid")
    assert s.n_counted == 3 and s.n_frames == 5
    expected = np.where(IOU_THRESHOLDS < 1 / 3, 1.0, 2 / 3)
    expected[-1] = 0.0
    np.testing.assert_allclose(s.success_curve, expected)
    assert s.precision == pytest.approx(1.0)
    assert s.norm_precision == pytest.approx(2 / 3)


def test_pysot_convention():
    pred, gt = _invalid_case()
    s = evaluate_sequence(pred, gt, "pysot")
    expected = np.where(IOU_THRESHOLDS < 1 / 3, 3 / 5, 2 / 5)
    expected[-1] = 0.0
    np.testing.assert_allclose(s.success_curve, expected)
    # precision: NaN GT centre -> hit; zero-width GT at x=30 has a positive centre -> measured (CLE 2, hit)
    assert s.precision == pytest.approx(5 / 5)
    # normalized: zero-width GT divides by 1e-16 -> a huge error (miss); frame 4 is 0.5 (miss)
    assert s.norm_precision == pytest.approx(3 / 5)


def test_ostrack_holds_previous_box_for_zero_size_predictions():
    gt = np.array([[0, 0, 10, 10]] * 3, float)
    pred = np.array([[0, 0, 10, 10], [1, 0, 10, 10], [50, 50, 0, 0]], float)
    held = evaluate_sequence(pred, gt, "ostrack")
    plain = evaluate_sequence(pred, gt, "exclude-invalid")
    assert held.success_curve[10] == pytest.approx(3 / 3)  # frame 2 takes frame 1's box (IoU 0.82)
    assert plain.success_curve[10] == pytest.approx(2 / 3)  # a zero-size box is just a miss


def test_nan_and_negative_predictions_are_misses():
    gt = np.array([[0, 0, 10, 10]] * 3, float)
    pred = np.array([[0, 0, 10, 10], NAN4, [0, 0, -10, 10]], float)
    for convention in ("ostrack", "exclude-invalid", "pysot"):
        s = evaluate_sequence(pred, gt, convention)
        assert s.success_curve[0] == pytest.approx(1 / 3), convention
        assert s.precision == pytest.approx(1 / 3), convention


def test_summary_weights_sequences_equally_and_skips_unscorable_ones():
    gt_a = np.array([[0, 0, 10, 10]] * 2, float)
    a = evaluate_sequence(np.array([[0, 0, 10, 10], [100, 100, 10, 10]], float), gt_a, "exclude-invalid")
    gt_b = np.array([[0, 0, 10, 10]] * 10, float)
    b = evaluate_sequence(gt_b.copy(), gt_b, "exclude-invalid")
    gt_c = np.array([NAN4, NAN4], float)
    c = evaluate_sequence(np.zeros((2, 4)), gt_c, "exclude-invalid")
    assert math.isnan(c.success_auc) and c.n_counted == 0
    summary = summarize([a, b, c])
    assert summary.n_sequences == 3 and summary.n_scored == 2
    assert summary.success_auc == pytest.approx((a.success_auc + b.success_auc) / 2)
    assert summary.precision == pytest.approx((0.5 + 1.0) / 2)  # not frame-weighted (that would be 11/12)


def test_bad_input_is_rejected_with_a_clear_error():
    gt = np.zeros((3, 4))
    with pytest.raises(ValueError, match="seqA: 2 predicted boxes for 3 GT frames"):
        evaluate_sequence(np.zeros((2, 4)), gt, name="seqA")
    with pytest.raises(ValueError, match="unknown convention"):
        evaluate_sequence(gt, gt, "vot")
    with pytest.raises(ValueError, match="shape"):
        evaluate_sequence(np.zeros((3, 5)), gt)


def test_paired_difference_is_the_mean_and_standard_error_of_the_per_sequence_gaps():
    a = {"s1": 30.0, "s2": 10.0, "s3": 20.0, "s4": 40.0}
    b = {"s4": 36.0, "s2": 12.0, "s1": 26.0, "s3": 20.0}  # paired by name, not by order
    mean, se = paired_difference(a, b)
    gaps = np.array([4.0, -2.0, 0.0, 4.0])
    assert mean == pytest.approx(1.5)
    assert se == pytest.approx(gaps.std(ddof=1) / 2.0)
    assert paired_difference(b, a) == pytest.approx((-1.5, se))
    with pytest.raises(ValueError, match="same two or more sequences"):
        paired_difference(a, {"s1": 1.0, "s2": 2.0, "s3": 3.0, "s5": 4.0})
    with pytest.raises(ValueError, match="same two or more sequences"):
        paired_difference({"s1": 1.0}, {"s1": 2.0})
