"""Tracking loss: heatmap geometry, focal / GIoU / L1 against hand-computed values, degenerate boxes."""

import math

import pytest
import torch

from sbmvtrack.losses.tracking import (
    focal_loss,
    gaussian_radius,
    giou,
    giou_loss,
    heatmap_params,
    l1_loss,
    target_heatmap,
    tracking_loss,
)

# For a square a x a box at overlap 0.7 the binding root is r3 = a (sqrt(2.8^2 + 4 * 2.8 * 0.3) - 2.8) / 2
# = a (sqrt(11.2) - 2.8) / 2 = 0.27332 a (divide-by-2 variant; divide-by-2a would give 0.09761 a).
SQUARE_RADIUS_PER_CELL = (math.sqrt(11.2) - 2.8) / 2


def test_gaussian_radius_square_boxes_use_divide_by_two_variant():
    sides = torch.tensor([1.0, 2.0, 4.0, 8.0])
    r = gaussian_radius(sides, sides, 0.7)
    assert torch.allclose(r, sides * SQUARE_RADIUS_PER_CELL, atol=1e-5)
    assert r[2].item() == pytest.approx(1.09328, abs=1e-4)


def test_gaussian_radius_elongated_box():
    # 8 x 1 cells: r3 = (-2*0.7*9 + sqrt(12.6^2 + 4*2.8*0.3*8)) / 2 = (-12.6 + sqrt(185.64)) / 2
    r = gaussian_radius(torch.tensor([8.0]), torch.tensor([1.0]), 0.7)
    assert r.item() == pytest.approx((-12.6 + math.sqrt(185.64)) / 2, abs=1e-5)


def test_heatmap_params_typical_small_and_large_targets():
    grid = 16
    boxes = torch.tensor([
        [0.375, 0.375, 0.25, 0.25],  # 4 x 4 cells, centre 8.0 -> r = 1
        [0.47, 0.47, 1 / 16, 1 / 16],  # 1 x 1 cells -> r = 0
        [0.25, 0.47, 0.5, 1 / 16],  # 8 x 1 cells (elongated) -> r = 0
        [0.25, 0.25, 0.5, 0.5],  # 8 x 8 cells -> r = 2
    ])
    p = heatmap_params(boxes, grid, 0.7)
    assert p.radius.tolist() == [1, 0, 0, 2]
    assert torch.allclose(p.sigma, torch.tensor([3 / 6, 1 / 6, 1 / 6, 5 / 6]))
    # centre of box 1: (0.47 + 1/32) * 16 = 8.02 -> 8
    assert p.center.tolist() == [[8, 8], [8, 8], [8, 8], [8, 8]]


def test_heatmap_values_peak_and_window():
    heat = target_heatmap(torch.tensor([[0.375, 0.375, 0.25, 0.25]]), 16, 0.7)[0, 0]
    assert heat.shape == (16, 16)
    assert heat[8, 8].item() == 1.0
    assert (heat == 1).sum().item() == 1
    # sigma = 0.5: one cell away exp(-1 / (2 * 0.25)) = exp(-2), diagonal exp(-4)
    assert heat[8, 9].item() == pytest.approx(math.exp(-2), rel=1e-5)
    assert heat[9, 9].item() == pytest.approx(math.exp(-4), rel=1e-5)
    assert heat[8, 10].item() == 0.0  # outside the (2r+1) window
    assert (heat > 0).sum().item() == 9


def test_heatmap_tiny_target_single_positive_and_edge_centre_clamped():
    heat = target_heatmap(torch.tensor([[0.1, 0.2, 0.01, 0.01], [0.99, 0.99, 0.02, 0.02]]), 16, 0.7)
    assert (heat[0] > 0).sum().item() == 1
    assert heat[0, 0, 3, 2].item() == 1.0  # centre (0.105, 0.205) * 16 = (1.68, 3.28) -> (2, 3)
    assert heat[1, 0, 15, 15].item() == 1.0  # centre 16.0 clamped into the grid


def test_focal_loss_hand_computed():
    target = torch.tensor([[[[1.0, 0.5], [0.0, 0.0]]]])
    pred = torch.tensor([[[[0.8, 0.3], [0.1, 0.6]]]])
    pos = math.log(0.8) * 0.2**2
    neg = (math.log(0.7) * 0.3**2 * 0.5**4) + (math.log(0.9) * 0.1**2) + (math.log(0.4) * 0.6**2)
    expected = -(pos + neg) / 1  # one positive cell
    assert focal_loss(pred, target).item() == pytest.approx(expected, rel=1e-5)
    assert expected == pytest.approx(0.341851, abs=1e-5)


def test_focal_loss_normalized_by_positives_over_batch():
    target = torch.zeros(2, 1, 2, 2)
    target[0, 0, 0, 0] = 1
    target[1, 0, 1, 1] = 1
    pred = torch.full((2, 1, 2, 2), 0.5)
    # 2 positives: log(0.5) * 0.25 each; 6 negatives: log(0.5) * 0.25 each; divided by 2
    expected = -(8 * math.log(0.5) * 0.25) / 2
    assert focal_loss(pred, target).item() == pytest.approx(expected, rel=1e-5)


def test_giou_and_l1_hand_computed():
    pred = torch.tensor([[0.0, 0.0, 0.5, 0.5]])
    gt = torch.tensor([[0.25, 0.25, 0.75, 0.75]])
    # inter 1/16, union 7/16, enclosure 9/16: GIoU = 1/7 - (2/16)/(9/16) = 1/7 - 2/9
    g, iou = giou(pred, gt)
    assert iou.item() == pytest.approx(1 / 7, rel=1e-5)
    assert g.item() == pytest.approx(1 / 7 - 2 / 9, rel=1e-5)
    assert giou_loss(pred, gt).item() == pytest.approx(1 - (1 / 7 - 2 / 9), rel=1e-5)
    assert l1_loss(pred, gt).item() == pytest.approx(0.25, rel=1e-6)


def test_identical_boxes_give_zero_giou_and_l1_loss():
    box = torch.tensor([[0.1, 0.2, 0.4, 0.7]])
    assert giou_loss(box, box).item() == pytest.approx(0.0, abs=1e-6)
    assert l1_loss(box, box).item() == 0.0


def test_degenerate_boxes_are_finite_with_finite_gradients():
    pred = torch.tensor([[0.3, 0.3, 0.3, 0.3], [0.5, 0.5, 0.4, 0.4], [0.2, 0.2, 0.6, 0.6]], requires_grad=True)
    gt = torch.tensor([[0.3, 0.3, 0.3, 0.3], [0.1, 0.1, 0.1, 0.1], [0.7, 0.7, 0.2, 0.2]])
    loss = giou_loss(pred, gt) + l1_loss(pred, gt)
    loss.backward()
    assert torch.isfinite(loss)
    assert torch.isfinite(pred.grad).all()


def test_tracking_loss_combines_terms_and_handles_zero_size_gt():
    torch.manual_seed(0)
    score = torch.rand(2, 1, 8, 8).clamp(1e-4, 1 - 1e-4).requires_grad_(True)
    pred = torch.tensor([[0.5, 0.5, 0.2, 0.3], [0.4, 0.6, 1e-4, 1e-4]], requires_grad=True)
    gt = torch.tensor([[0.4, 0.35, 0.2, 0.3], [0.5, 0.5, 0.0, 0.0]])
    terms = tracking_loss(score, pred, gt, giou_weight=2.0, l1_weight=5.0)
    assert terms.total.item() == pytest.approx(
        terms.cls.item() + 2 * terms.giou.item() + 5 * terms.l1.item(), rel=1e-6)
    terms.total.backward()
    assert torch.isfinite(score.grad).all() and torch.isfinite(pred.grad).all()


def test_tracking_loss_rejects_non_finite_ground_truth():
    with pytest.raises(ValueError, match="x_box"):
        tracking_loss(torch.full((1, 1, 4, 4), 0.5), torch.full((1, 4), 0.5),
                      torch.tensor([[float("nan"), 0.1, 0.2, 0.2]]))


def test_negative_pairs_get_no_positive_cell_and_no_box_term():
    torch.manual_seed(0)
    score = torch.rand(3, 1, 8, 8).clamp(1e-4, 1 - 1e-4)
    pred = torch.tensor([[0.5, 0.5, 0.2, 0.3], [0.4, 0.6, 0.1, 0.1], [0.3, 0.3, 0.5, 0.2]])
    gt = torch.tensor([[0.4, 0.35, 0.2, 0.3], [0.5, 0.5, 0.2, 0.2], [0.1, 0.1, 0.3, 0.3]])
    positive = torch.tensor([True, False, True])
    terms = tracking_loss(score, pred, gt, positive=positive)
    keep = positive.nonzero().flatten()
    subset = tracking_loss(score[keep], pred[keep], gt[keep])
    assert terms.giou.item() == pytest.approx(subset.giou.item(), rel=1e-6)
    assert terms.l1.item() == pytest.approx(subset.l1.item(), rel=1e-6)
    # the negative's cells all count as background: its heatmap is zero, so only its negative term adds
    heat = target_heatmap(gt, 8)
    heat[1] = 0.0
    assert terms.cls.item() == pytest.approx(focal_loss(score, heat).item(), rel=1e-6)
    everyone = tracking_loss(score, pred, gt, positive=torch.ones(3, dtype=torch.bool))
    assert everyone.total.item() == pytest.approx(tracking_loss(score, pred, gt).total.item(), rel=1e-6)
