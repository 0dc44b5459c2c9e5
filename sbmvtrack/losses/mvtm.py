"""Masked Multi-View Target Modeling (MVTM, Sec. 3.4, Eqs. 16-19): Cox masks, Target-Aware Pooling, projection head.

Everything here is training-only: the objective owns the projection head and builds the masked views;
the inference model has none of it.

Cox-process masks (the recipe of ORTrack's public code), per sample of a view of side s px:
- the image is cut into a (s/16) x (s/16) block grid (``mask_block`` = 16 px, one block per token);
- the intensity is an isotropic Gaussian centred on the crop with std = s/2 px, evaluated at the block
  centres (the discrete equivalent of resizing the pixel-level Gaussian to the block grid) and normalized
  to sum 1;
- Lambda ~ Poisson(int(mask_ratio * cells)) and lambda = Lambda * intensity; points are drawn by thinning:
  n ~ Poisson(max(lambda) * cells) uniform cells, each kept with probability lambda / max(lambda);
- every block hit by at least one point is zeroed in the *normalized* image (i.e. set to the mean colour).
  Duplicate points fall on the same block, so the expected masked fraction is
  mean_c [1 - exp(-mu (1 - exp(-I_c)))] with mu = int(0.3 cells) (Poisson generating function): 25.4 % for
  an 8x8 template (128 px), 25.5 % for a 16x16 search (256 px), 21.4 % for a 4x4 one (64 px; int(4.8) = 4).
  The per-draw fraction has a std of about 7 % at 8x8, so a 10k-draw mean has a std of about 0.07 %; the
  tests require it within 0.5 % of the expectation and inside the band [23 %, 27 %] for 8x8 and 16x16.
- Randomness comes from an explicitly seeded ``torch.Generator`` (CPU), so the same seed gives the same masks.

Search view X (``loss.mvtm.search_mask``; the paper does not say): ``cox`` (default) masks X with the same
process on its own 16-px grid, intensity centred on the search crop. Because the search target lies near
the crop centre (the centre jitter is at most 1.5 sqrt(wh) inside a 4 sqrt(wh) crop), this occludes parts of
the target at about the same rate as on the templates, plus some background. ``none`` leaves X unmasked.

Masked branch: the masked Z1, Z2 and X go through ``model.forward_features`` with the *same* RPM layouts as
the clean branch (only the image content differs), shared weights, no head. It runs with BatchNorm
running-statistics updates switched off (batch statistics are still used, as in any training pass), so the
inference model's BN statistics only ever see clean images.

Target-Aware Pooling (Eq. 16): A_{i,p} is a Gaussian centred on view i's target box centre with per-axis
std = ``tap_sigma`` * box w, h (default 1/4: +-2 std spans the box), floored at half a token so tiny targets
still spread over the token grid; it is normalized to sum 1 over the view's tokens (computed as a softmax of
the log-Gaussian, so it never divides by 0).

Losses (l2n = L2 normalization, squared distances averaged over the batch):
- L_rec = (1/3) sum_{i in 1,2,x} ||l2n(q~_i) - l2n(q_i)||^2;
- L_con = (1/2) (||l2n(q_2) - l2n(q_1)||^2 + ||l2n(q_x) - l2n(q_1)||^2), on the clean embeddings: Z1, the
  earlier template frame that is never replaced, is the identity anchor. Gradients flow through both sides,
  as the equations are written;
- L_MVTM = L_rec + lambda_con L_con. Modes (Table 5): off / rec / con / both. ``con`` needs no masked
  branch, so it costs no extra forward pass.

Stop-gradient (``loss.mvtm.stop_grad``, not in the paper): with gradients through both sides the cheapest
way to lower L_rec and L_con is to map every view to one constant embedding (collapse; at CPU scale the
loss falls to ~1e-3 within ~50 steps). ``clean`` detaches L_rec's clean targets q_i (the masked branch is
pulled to the clean one, not the reverse), ``anchor`` detaches L_con's anchor q_1 (Z2 and X are pulled
to Z1), ``both`` does both; the loss values are unchanged, only the gradient flow. ``embedding_spread``
is the collapse statistic the trainer logs (``mvtm_spread``): the variance across the batch of the
L2-normalized clean embeddings, summed over dimensions and averaged over views (0 = collapsed; for
random unit vectors in d dimensions it is about 1).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch import Tensor

from sbmvtrack.foundation.config.schema import MVTM_MODES
from sbmvtrack.foundation.config.schema import MVTM_SEARCH_MASKS as SEARCH_MASKS

VIEWS = ("z1", "z2", "x")


# ----------------------------------------------------------------------------------------------
# Cox-process masks
# ----------------------------------------------------------------------------------------------


def cox_intensity(side_px: int, block: int = 16) -> Tensor:
    """(g, g) intensity: Gaussian (std = side/2 px) at the block centres, centred on the crop, sum 1."""
    if side_px % block:
        raise ValueError(f"Cox mask: image side {side_px} px is not a multiple of the {block}-px block")
    g = side_px // block
    c = (torch.arange(g, dtype=torch.float64) + 0.5) * block - side_px / 2
    std = side_px / 2
    w = torch.exp(-(c[:, None] ** 2 + c[None, :] ** 2) / (2 * std * std))
    return (w / w.sum()).float()


def cox_block_masks(
    batch: int, side_px: int, generator: torch.Generator, block: int = 16, ratio: float = 0.3
) -> Tensor:
    """(batch, g, g) bool block masks drawn from the Cox process (see the module docstring)."""
    intensity = cox_intensity(side_px, block).flatten()
    cells = intensity.numel()
    mu = float(int(ratio * cells))
    big_lambda = torch.poisson(torch.full((batch,), mu), generator=generator)
    lam = big_lambda[:, None] * intensity[None, :]  # (B, cells)
    lam_max = lam.max(dim=1).values
    n = torch.poisson(lam_max * cells, generator=generator).long()
    n_max = int(n.max().item()) if batch else 0
    counts = torch.zeros(batch, cells)
    if n_max > 0:
        idx = torch.randint(cells, (batch, n_max), generator=generator)
        u = torch.rand(batch, n_max, generator=generator)
        accept = lam.gather(1, idx) / lam_max.clamp(min=1e-12)[:, None]
        keep = (torch.arange(n_max)[None, :] < n[:, None]) & (u < accept)
        counts.scatter_add_(1, idx, keep.float())
    g = side_px // block
    return (counts > 0).view(batch, g, g)


def apply_block_masks(images: Tensor, masks: Tensor, block: int = 16) -> Tensor:
    """Zero the masked blocks of normalized (B, C, H, W) images (zero = the mean colour)."""
    pixel = masks.to(images.device, non_blocking=True).repeat_interleave(block, 1).repeat_interleave(block, 2)
    if pixel.shape[-2:] != images.shape[-2:]:
        raise ValueError(f"mask grid {tuple(masks.shape[-2:])} x {block} px does not cover images "
                         f"{tuple(images.shape[-2:])}")
    return images * (~pixel).unsqueeze(1).to(images.dtype)


def masked_views(
    images: Mapping[str, Tensor],
    generator: torch.Generator,
    block: int = 16,
    ratio: float = 0.3,
    search_mask: str = "cox",
) -> tuple[dict[str, Tensor], dict[str, Tensor]]:
    """Masked copies of the z1, z2, x images and their block masks."""
    if search_mask not in SEARCH_MASKS:
        raise ValueError(f"loss.mvtm.search_mask: unknown value '{search_mask}' "
                         f"(choose from {', '.join(SEARCH_MASKS)})")
    out, masks = {}, {}
    for view in VIEWS:
        img = images[view]
        if img.shape[-1] != img.shape[-2]:
            raise ValueError(f"Cox mask: view '{view}' is not square: {tuple(img.shape)}")
        m = cox_block_masks(img.shape[0], img.shape[-1], generator, block, ratio)
        if view == "x" and search_mask == "none":
            m = torch.zeros_like(m)
        masks[view] = m
        out[view] = apply_block_masks(img, m, block)
    return out, masks


# ----------------------------------------------------------------------------------------------
# Target-Aware Pooling and projection head
# ----------------------------------------------------------------------------------------------


def tap_weights(boxes_xywh: Tensor, grid_h: int, grid_w: int, sigma_factor: float = 0.25) -> Tensor:
    """(B, grid_h * grid_w) Gaussian target-aware weights of normalized boxes; each row sums to 1."""
    boxes = boxes_xywh.float()
    cx = boxes[:, 0] + 0.5 * boxes[:, 2]
    cy = boxes[:, 1] + 0.5 * boxes[:, 3]
    sx = (sigma_factor * boxes[:, 2].clamp(min=0)).clamp(min=0.5 / grid_w)
    sy = (sigma_factor * boxes[:, 3].clamp(min=0)).clamp(min=0.5 / grid_h)
    u = (torch.arange(grid_w, device=boxes.device, dtype=torch.float32) + 0.5) / grid_w
    v = (torch.arange(grid_h, device=boxes.device, dtype=torch.float32) + 0.5) / grid_h
    lx = -((u[None, :] - cx[:, None]) ** 2) / (2 * sx[:, None] ** 2)  # (B, W)
    ly = -((v[None, :] - cy[:, None]) ** 2) / (2 * sy[:, None] ** 2)  # (B, H)
    logits = ly[:, :, None] + lx[:, None, :]
    return torch.softmax(logits.flatten(1), dim=1)


def target_aware_pool(features: Tensor, boxes_xywh: Tensor, sigma_factor: float = 0.25) -> Tensor:
    """Eq. 16: (B, C, h, w) features -> (B, C) target-weighted average."""
    b, c, h, w = features.shape
    a = tap_weights(boxes_xywh, h, w, sigma_factor).to(features.dtype)
    return torch.einsum("bcp,bp->bc", features.flatten(2), a)


class ProjectionHead(nn.Module):
    """Linear-ReLU-Linear embedding of pooled features (training only)."""

    def __init__(self, in_dim: int, hidden: int = 256, out_dim: int = 128) -> None:
        super().__init__()
        self.fc1 = nn.Linear(in_dim, hidden)
        self.fc2 = nn.Linear(hidden, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.relu(self.fc1(x)))


# ----------------------------------------------------------------------------------------------
# Losses
# ----------------------------------------------------------------------------------------------


def _sq_dist(a: Tensor, b: Tensor) -> Tensor:
    """Batch mean of ||l2n(a) - l2n(b)||^2."""
    return (F.normalize(a.float(), dim=-1) - F.normalize(b.float(), dim=-1)).pow(2).sum(-1).mean()


def rec_loss(q_masked: Mapping[str, Tensor], q_clean: Mapping[str, Tensor], stop_clean: bool = False) -> Tensor:
    """Eq. 17: mean over the three views of the masked-to-clean distance (clean targets detached if asked)."""
    return sum(_sq_dist(q_masked[v], q_clean[v].detach() if stop_clean else q_clean[v]) for v in VIEWS) / len(VIEWS)


def con_loss(q_clean: Mapping[str, Tensor], stop_anchor: bool = False) -> Tensor:
    """Eq. 18: Z2 and X against the identity anchor Z1 (detached if asked)."""
    anchor = q_clean["z1"].detach() if stop_anchor else q_clean["z1"]
    return 0.5 * (_sq_dist(q_clean["z2"], anchor) + _sq_dist(q_clean["x"], anchor))


def embedding_spread(q_clean: Mapping[str, Tensor]) -> Tensor:
    """Collapse statistic: batch variance of the L2-normalized embeddings, summed over dims, mean over views."""
    spreads = [F.normalize(q_clean[v].detach().float(), dim=-1).var(dim=0, unbiased=False).sum() for v in VIEWS]
    return torch.stack(spreads).mean()


@dataclass
class MVTMTerms:
    total: Tensor
    rec: Tensor
    con: Tensor
    spread: Tensor  # embedding_spread of the clean embeddings (0 when MVTM is off)


def check_mode(mode: str) -> str:
    if mode not in MVTM_MODES:
        raise ValueError(f"loss.mvtm.mode: unknown mode '{mode}' (choose from {', '.join(MVTM_MODES)})")
    return mode


def uses_rec(mode: str) -> bool:
    return mode in ("rec", "both")


def uses_con(mode: str) -> bool:
    return mode in ("con", "both")


def stops_clean(stop_grad: str) -> bool:
    return stop_grad in ("clean", "both")


def stops_anchor(stop_grad: str) -> bool:
    return stop_grad in ("anchor", "both")
