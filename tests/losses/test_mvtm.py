"""MVTM parts: Cox masks (statistics, seeding, application), TAP, projection head, L_rec / L_con."""

import math

import pytest
import torch

from sbmvtrack.losses.mvtm import (
    VIEWS,
    ProjectionHead,
    apply_block_masks,
    con_loss,
    cox_block_masks,
    cox_intensity,
    embedding_spread,
    masked_views,
    rec_loss,
    tap_weights,
    target_aware_pool,
)
from sbmvtrack.losses.objective import build_objective
from sbmvtrack.models import build_model


def _expected_fraction(side: int) -> float:
    """E[masked fraction] = mean_c 1 - exp(-mu (1 - exp(-I_c))), mu = int(0.3 cells)."""
    intensity = cox_intensity(side).double().flatten()
    mu = int(0.3 * intensity.numel())
    return (1 - torch.exp(-mu * (1 - torch.exp(-intensity)))).mean().item()


def test_cox_intensity_is_centred_gaussian_summing_to_one():
    inten = cox_intensity(128, 16)
    assert inten.shape == (8, 8)
    assert inten.sum().item() == pytest.approx(1.0, abs=1e-6)
    assert torch.allclose(inten, inten.flip(0)) and torch.allclose(inten, inten.T)
    # std = 64 px: the corner block centre (-56, -56) vs. the central one (-8, -8)
    ratio = math.exp(-(2 * 56**2 - 2 * 8**2) / (2 * 64**2))
    assert (inten[0, 0] / inten[3, 3]).item() == pytest.approx(ratio, rel=1e-5)


@pytest.mark.parametrize("side", [128, 256])
def test_cox_mask_fraction_over_10k_draws_in_band(side):
    # Documented band (losses/mvtm.py): within 0.5 % of the expectation and inside [23 %, 27 %].
    masks = cox_block_masks(10_000, side, torch.Generator().manual_seed(123))
    frac = masks.float().mean().item()
    assert abs(frac - _expected_fraction(side)) < 0.005
    assert 0.23 <= frac <= 0.27
    # masks vary from draw to draw, and some blocks stay visible in most draws
    assert masks.float().mean((1, 2)).std().item() > 0.02


def test_cox_masks_concentrate_at_the_centre():
    masks = cox_block_masks(10_000, 128, torch.Generator().manual_seed(5)).float().mean(0)
    assert masks[3:5, 3:5].mean() > masks[0, 0]


def test_same_seed_same_mask_different_seed_different_mask():
    a = cox_block_masks(16, 128, torch.Generator().manual_seed(7))
    b = cox_block_masks(16, 128, torch.Generator().manual_seed(7))
    c = cox_block_masks(16, 128, torch.Generator().manual_seed(8))
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_zero_ratio_gives_empty_masks_and_odd_size_is_rejected():
    assert not cox_block_masks(8, 128, torch.Generator().manual_seed(0), ratio=0.0).any()
    with pytest.raises(ValueError, match="multiple"):
        cox_intensity(100, 16)


def test_apply_block_masks_zeros_exactly_the_masked_blocks():
    images = torch.randn(2, 3, 32, 32) + 5.0  # nowhere zero
    masks = torch.zeros(2, 2, 2, dtype=torch.bool)
    masks[0, 0, 1] = True
    masks[1, 1, 0] = True
    out = apply_block_masks(images, masks, 16)
    assert (out[0, :, :16, 16:] == 0).all() and (out[1, :, 16:, :16] == 0).all()
    assert (out == 0).sum().item() == 2 * 3 * 16 * 16
    keep = out != 0
    assert torch.equal(out[keep], images[keep])


def test_masked_views_search_mask_option():
    images = {"z1": torch.ones(2, 3, 64, 64), "z2": torch.ones(2, 3, 64, 64), "x": torch.ones(2, 3, 128, 128)}
    _, masks = masked_views(images, torch.Generator().manual_seed(1), search_mask="none")
    assert not masks["x"].any()
    out, masks = masked_views(images, torch.Generator().manual_seed(1), search_mask="cox")
    assert masks["x"].shape == (2, 8, 8) and masks["z1"].shape == (2, 4, 4)
    assert torch.equal(out["x"][:, 0] == 0, masks["x"].repeat_interleave(16, 1).repeat_interleave(16, 2))
    with pytest.raises(ValueError, match="search_mask"):
        masked_views(images, torch.Generator(), search_mask="random")


def test_tap_weights_peak_at_box_centre_and_sum_to_one():
    boxes = torch.tensor([[0.25, 0.25, 0.5, 0.5], [0.0625, 0.5625, 0.25, 0.125], [0.9, 0.9, 0.0, 0.0]])
    w = tap_weights(boxes, 8, 8)
    assert torch.allclose(w.sum(1), torch.ones(3))
    grid = w.view(3, 8, 8)
    peaks = [divmod(int(i), 8) for i in grid.flatten(1).argmax(1)]
    # box centres (0.5, 0.5) -> tokens 3/4 tie (pick the first), (0.1875, 0.625) -> col 1, row 4/5
    assert peaks[0] in {(3, 3), (3, 4), (4, 3), (4, 4)}
    assert peaks[1][1] == 1 and peaks[1][0] in {4, 5}
    assert peaks[2] == (7, 7)  # a zero-size box still gives a finite, normalized map
    assert torch.isfinite(w).all()
    # symmetric around the centre of box 0
    assert torch.allclose(grid[0], grid[0].flip(0), atol=1e-7)


def test_tap_pooling_is_weighted_average():
    feats = torch.randn(2, 5, 4, 4)
    boxes = torch.tensor([[0.0, 0.0, 1.0, 1.0], [0.5, 0.0, 0.5, 0.5]])
    pooled = target_aware_pool(feats, boxes)
    w = tap_weights(boxes, 4, 4)
    manual = torch.stack([(feats[b].flatten(1) * w[b]).sum(1) for b in range(2)])
    assert torch.allclose(pooled, manual, atol=1e-6)
    constant = torch.full((1, 5, 4, 4), 3.0)
    assert torch.allclose(target_aware_pool(constant, boxes[:1]), torch.full((1, 5), 3.0))


def test_projection_head_is_a_nonlinear_mlp_that_the_mvtm_losses_train():
    torch.manual_seed(0)
    head = ProjectionHead(64, 32, 16)
    assert head(torch.randn(3, 64)).shape == (3, 16)
    assert (head.fc1.in_features, head.fc1.out_features, head.fc2.in_features) == (64, 32, 32)
    a, b = torch.randn(2, 1, 64)
    affine_gap = head(a + b) + head(torch.zeros(1, 64)) - head(a) - head(b)  # zero for any affine map
    assert affine_gap.abs().max() > 1e-3
    clean = {v: head(torch.randn(4, 64)) for v in VIEWS}
    masked = {v: head(torch.randn(4, 64)) for v in VIEWS}
    (rec_loss(masked, clean) + con_loss(clean)).backward()
    for layer in (head.fc1, head.fc2):
        assert layer.weight.grad is not None and layer.weight.grad.abs().sum() > 0


def test_projection_head_lives_on_the_objective_not_on_the_model(tiny_cfg):
    tiny_cfg.loss.mvtm.mode = "both"
    model = build_model(tiny_cfg.model)
    objective = build_objective(tiny_cfg.loss, model)
    assert isinstance(objective.proj, ProjectionHead)
    assert objective.proj.fc1.in_features == model.feature_dim  # it embeds the backbone's pooled features
    assert objective.proj.fc2.out_features == tiny_cfg.loss.mvtm.proj_dim
    assert not any(isinstance(m, ProjectionHead) for m in model.modules())
    assert not any("proj." in key for key in model.state_dict())  # inference checkpoints never carry it


def test_rec_loss_zero_for_identical_embeddings_and_scale_invariant():
    q = {v: torch.randn(4, 8) for v in ("z1", "z2", "x")}
    assert rec_loss(q, q).item() == pytest.approx(0.0, abs=1e-7)
    scaled = {v: 3.0 * t for v, t in q.items()}
    assert rec_loss(scaled, q).item() == pytest.approx(0.0, abs=1e-6)


def test_rec_and_con_hand_computed():
    e0, e1 = torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 2.0]])
    # orthogonal unit vectors: squared distance 2; opposite: 4
    clean = {"z1": e0, "z2": e1, "x": -e0}
    masked = {"z1": e0, "z2": 5 * e0, "x": e0}
    assert rec_loss(masked, clean).item() == pytest.approx((0 + 2 + 4) / 3, rel=1e-6)
    assert con_loss(clean).item() == pytest.approx(0.5 * (2 + 4), rel=1e-6)


def _views(seed: int, batch: int = 6, dim: int = 8) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {v: torch.randn(batch, dim, generator=g, requires_grad=True) for v in VIEWS}


@pytest.mark.parametrize("stop", [False, True])
def test_rec_stop_gradient_cuts_exactly_the_clean_targets(stop):
    masked, clean = _views(0), _views(1)
    loss = rec_loss(masked, clean, stop_clean=stop)
    assert loss.item() == pytest.approx(rec_loss(masked, clean).item(), rel=1e-7)  # same value
    loss.backward()
    assert all(masked[v].grad.abs().sum() > 0 for v in VIEWS)  # the masked branch always learns
    for v in VIEWS:
        assert (clean[v].grad is None) == stop
        if not stop:
            assert clean[v].grad.abs().sum() > 0


@pytest.mark.parametrize("stop", [False, True])
def test_con_stop_gradient_cuts_exactly_the_anchor(stop):
    q, q_ref = _views(2), _views(2)
    loss = con_loss(q, stop_anchor=stop)
    ref = con_loss(q_ref)
    assert loss.item() == pytest.approx(ref.item(), rel=1e-7)
    loss.backward()
    ref.backward()
    assert (q["z1"].grad is None) == stop
    for v in ("z2", "x"):  # the pulled views get the same gradient either way
        assert torch.allclose(q[v].grad, q_ref[v].grad)


def test_embedding_spread_is_zero_when_collapsed_and_about_one_when_random():
    row = torch.randn(1, 16)
    collapsed = {v: row.expand(32, 16) * (i + 1) for i, v in enumerate(VIEWS)}  # scale does not matter
    assert embedding_spread(collapsed).item() == pytest.approx(0.0, abs=1e-6)
    g = torch.Generator().manual_seed(3)
    spread = embedding_spread({v: torch.randn(4096, 16, generator=g) for v in VIEWS}).item()
    assert spread == pytest.approx(1.0, abs=0.02)
