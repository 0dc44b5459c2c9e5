"""The SBMVTrack training objective (Sec. 3.5, Eq. 21): L = L_track + lambda_EWSB L_EWSB + lambda_MVTM L_MVTM.

One training step of ``objective(model, batch)``:
1. RPM layouts are drawn once (from the objective's generator, see Randomness) and shared by both branches.
2. The clean branch ``model(z1, z2, x, layouts)`` runs inside a differentiable SpikeRecorder when EWSB
   is on; only this branch feeds EWSB, since it is the network that runs at inference.
3. L_track from the score map, the decoded boxes and ``x_box`` (losses/tracking.py).
4. L_EWSB from the recorded rates and the neuron costs C_l, computed once here from
   ``accounting.neuron_costs(layer_table(model))`` (losses/ewsb.py says which neurons form L).
5. MVTM (losses/mvtm.py): TAP + projection head on the clean features; for ``rec`` / ``both`` the masked
   views go through ``model.forward_features`` with the same layouts (no head), BN running statistics
   frozen for that pass.
The projection head is a submodule of the objective, never of the model; give the objective's
parameters to the optimizer alongside the model's.

Randomness: layouts and masks come from the objective's own CPU ``torch.Generator``, seeded explicitly
(``build_objective(..., seed=)`` or :meth:`SBMVTrackObjective.set_seed`, e.g. with a per-rank seed so that
DDP ranks draw different masks); the same seed gives the same masks. Its state is the module's
``_extra_state`` (a uint8 tensor, safe for ``torch.load(weights_only=True)``), so a resumed run continues
the same stream.

SyncBN (``share_orientations``): BatchNorm under SyncBN makes one collective per call, and the model runs
one sub-batch per canvas orientation, so every process must run the same sub-batches. A second generator,
seeded alike on every rank, then draws each sample's orientation; the placement within it and the masks
still come from the per-rank generator.

``stats`` holds a 0-dim tensor on the loss's device for every key in STAT_KEYS (detached, float32; a term
that is off is 0). ``r_ew`` and ``saturation`` (Eqs. 12 and 14, energy-weighted) are measured in every EWSB
mode, without gradient where the loss does not use them, so runs with and without EWSB compare from their
logs; ``mvtm_spread`` is MVTM's collapse statistic (losses/mvtm.py), 0 when MVTM is off. Nothing is
copied to the host: the trainer sums them on the device and reads them once per logged step; call
``float(v)`` to read one.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager, nullcontext

import torch
from torch import Tensor, nn

from sbmvtrack.energy.accounting import SpikeRecorder, layer_table, neuron_costs
from sbmvtrack.foundation.config.schema import MVTM_SEARCH_MASKS, LossConfig, MVTMConfig
from sbmvtrack.models.head import decode_at

from .ewsb import EWSBLoss, EWSBTerms
from .mvtm import (
    VIEWS,
    MVTMTerms,
    ProjectionHead,
    check_mode,
    con_loss,
    embedding_spread,
    masked_views,
    rec_loss,
    stops_anchor,
    stops_clean,
    target_aware_pool,
    uses_con,
    uses_rec,
)
from .tracking import TrackingTerms, heatmap_params, tracking_loss

# The keys of the stats dict, in order (training/logger.py logs them in this order).
STAT_KEYS = ("loss", "loss_track", "loss_cls", "loss_giou", "loss_l1", "loss_ewsb", "loss_budget",
             "loss_sat", "loss_mvtm", "loss_rec", "loss_con", "r_ew", "saturation", "mvtm_spread")
BATCH_KEYS = ("z1", "z2", "x", "z1_box", "z2_box", "x_box")


def _unwrap(model: nn.Module) -> nn.Module:
    """The bare network behind a DistributedDataParallel / DataParallel wrapper."""
    return getattr(model, "module", model)


@contextmanager
def frozen_bn_stats(model: nn.Module) -> Iterator[None]:
    """BatchNorm uses batch statistics but does not update its running statistics (masked branch)."""
    bns = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm) and m.track_running_stats]
    for m in bns:
        m.track_running_stats = False
    try:
        yield
    finally:
        for m in bns:
            m.track_running_stats = True


def check_mvtm_settings(cfg: MVTMConfig) -> None:
    if cfg.search_mask not in MVTM_SEARCH_MASKS:
        raise ValueError(f"loss.mvtm.search_mask: unknown value '{cfg.search_mask}' "
                         f"(choose from {', '.join(MVTM_SEARCH_MASKS)})")
    if cfg.tap_sigma <= 0:
        raise ValueError(f"loss.mvtm.tap_sigma must be > 0, got {cfg.tap_sigma}")
    if cfg.mask_ratio < 0:
        raise ValueError(f"loss.mvtm.mask_ratio must be >= 0, got {cfg.mask_ratio}")
    if cfg.mask_block <= 0:
        raise ValueError(f"loss.mvtm.mask_block must be a positive pixel count, got {cfg.mask_block}")


def check_batch(batch: Mapping[str, Tensor]) -> int:
    missing = [k for k in BATCH_KEYS if k not in batch]
    if missing:
        raise KeyError(f"training batch lacks key(s) {', '.join(missing)} (has: {', '.join(sorted(batch))})")
    b = batch["x"].shape[0]
    for key in BATCH_KEYS:
        t = batch[key]
        if t.shape[0] != b:
            raise ValueError(f"training batch key '{key}' has batch size {t.shape[0]}, 'x' has {b}")
        if key.endswith("_box") and tuple(t.shape) != (b, 4):
            raise ValueError(f"training batch key '{key}' must be (B, 4) normalized (x, y, w, h), got "
                             f"{tuple(t.shape)}")
    return b


class SBMVTrackObjective(nn.Module):
    """Tracking + EWSB + MVTM losses; owns the (training-only) MVTM projection head."""

    def __init__(self, cfg: LossConfig, model: nn.Module, seed: int = 0) -> None:
        super().__init__()
        self.cfg = cfg
        net = _unwrap(model)
        self.mvtm_mode = check_mode(cfg.mvtm.mode)
        check_mvtm_settings(cfg.mvtm)
        costs = neuron_costs(layer_table(net))  # also with EWSB off: r_ew is monitored in every mode
        self.ewsb = EWSBLoss(cfg.ewsb, costs)
        self.proj = (ProjectionHead(net.feature_dim, cfg.mvtm.proj_hidden, cfg.mvtm.proj_dim)
                     if self.mvtm_mode != "off" else None)
        self.generator = torch.Generator(device="cpu")
        self.orientation_generator: torch.Generator | None = None
        self.set_seed(seed)

    def set_seed(self, seed: int) -> None:
        """Reseed the layout / mask stream (e.g. with a per-rank seed)."""
        self.generator.manual_seed(int(seed))

    def share_orientations(self, seed: int) -> None:
        """Draw canvas orientations from a stream seeded with ``seed`` (the same on every rank; SyncBN)."""
        self.orientation_generator = torch.Generator(device="cpu")
        self.orientation_generator.manual_seed(int(seed))

    def get_extra_state(self) -> dict:
        state = {"generator": self.generator.get_state()}
        if self.orientation_generator is not None:
            state["orientation_generator"] = self.orientation_generator.get_state()
        return state

    def set_extra_state(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        if self.orientation_generator is not None and "orientation_generator" in state:
            self.orientation_generator.set_state(state["orientation_generator"])

    # ------------------------------------------------------------------------------------------

    def forward(self, model: nn.Module, batch: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        track, ew, mv = self.loss_terms(model, batch)
        loss = track.total + self.cfg.ewsb.weight * ew.total + self.cfg.mvtm.weight * mv.total
        values = [loss, track.total, track.cls, track.giou, track.l1, ew.total, ew.budget, ew.sat,
                  mv.total, mv.rec, mv.con, ew.r_ew, ew.saturation, mv.spread]
        # One stacked device tensor for all statistics; no host copy here (see the module docstring).
        device = track.total.device
        flat = torch.stack([v.detach().float().reshape(()).to(device, non_blocking=True) for v in values])
        return loss, dict(zip(STAT_KEYS, flat.unbind(), strict=True))

    def loss_terms(self, model: nn.Module, batch: Mapping[str, Tensor]) -> tuple[TrackingTerms, EWSBTerms, MVTMTerms]:
        """The three unweighted terms of Eq. 21, graph-connected (e.g. to compare their gradients)."""
        b = check_batch(batch)
        net = _unwrap(model)
        generator = self.generator
        if self.orientation_generator is None:
            layouts = net.sample_layouts(b, generator)
        else:
            layouts = net.sample_layouts(b, generator, self.orientation_generator)
        out, rates, sat = self._clean_branch(model, net, batch, layouts)
        positive = None
        if "negative" in batch:  # data.negative_prob > 0
            if self.mvtm_mode != "off":
                raise ValueError("data.negative_prob needs loss.mvtm.mode off: MVTM's cross-view terms would tie a "
                                 "negative pair's templates to an unrelated search target")
            positive = ~batch["negative"].bool()
        track = tracking_loss(out["score_map"], self._regressed_boxes(out, batch["x_box"]), batch["x_box"],
                              **self._tracking_kwargs(), positive=positive)
        zero = torch.zeros((), device=track.total.device)
        ew = self.ewsb(rates, sat)
        mv = self._mvtm(net, batch, out["features"], layouts, generator, zero)
        return track, ew, mv

    def _regressed_boxes(self, out: Mapping[str, Tensor], gt_xywh: Tensor) -> Tensor:
        """The boxes GIoU and L1 train: at the predicted peak (paper) or at the target's own cell."""
        if self.cfg.tracking.regress_at == "peak":
            return out["pred_boxes"]
        centre = heatmap_params(gt_xywh, out["size_map"].shape[-1]).center
        return decode_at(out["size_map"], out["offset_map"], centre[:, 0], centre[:, 1])

    def _tracking_kwargs(self) -> dict:
        t = self.cfg.tracking
        return {"giou_weight": t.giou_weight, "l1_weight": t.l1_weight, "focal_alpha": t.focal_alpha,
                "focal_beta": t.focal_beta, "min_overlap": t.heatmap_min_overlap}

    def _clean_branch(self, model: nn.Module, net: nn.Module, batch: Mapping[str, Tensor], layouts: list[str]
                      ) -> tuple[dict, dict[str, Tensor], dict[str, Tensor]]:
        """The clean forward pass inside a SpikeRecorder: graph-connected rates when EWSB is on, detached
        (monitoring only) when it is off."""
        recorder = SpikeRecorder(net, differentiable=True, stats=self.ewsb.recorder_stats(),
                                 track_grad=self.ewsb.enabled)
        with recorder:
            out = model(batch["z1"], batch["z2"], batch["x"], layouts=layouts)
        return out, recorder.rates(), recorder.stat("sat")

    def _embed(self, features: Mapping[str, Tensor], batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        sigma = self.cfg.mvtm.tap_sigma
        return {v: self.proj(target_aware_pool(features[v], batch[f"{v}_box"], sigma)) for v in VIEWS}

    def _mvtm(self, net: nn.Module, batch: Mapping[str, Tensor], features: Mapping[str, Tensor],
              layouts: list[str], generator: torch.Generator, zero: Tensor) -> MVTMTerms:
        if self.mvtm_mode == "off":
            return MVTMTerms(zero, zero, zero, zero)
        cfg = self.cfg.mvtm
        q = self._embed(features, batch)
        rec = con = zero
        if uses_rec(self.mvtm_mode):
            images, _ = masked_views({v: batch[v] for v in VIEWS}, generator, cfg.mask_block,
                                     cfg.mask_ratio, cfg.search_mask)
            bn_guard = frozen_bn_stats(net) if net.training else nullcontext()
            with bn_guard:
                masked = net.forward_features(images["z1"], images["z2"], images["x"], layouts=layouts)
            rec = rec_loss(self._embed(masked, batch), q, stop_clean=stops_clean(cfg.stop_grad))
        if uses_con(self.mvtm_mode):
            con = con_loss(q, stop_anchor=stops_anchor(cfg.stop_grad))
        return MVTMTerms(rec + cfg.lambda_con * con, rec, con, embedding_spread(q))


def build_objective(cfg: LossConfig, model: nn.Module, seed: int = 0) -> SBMVTrackObjective:
    """The training objective for ``model`` (its neuron costs are read once, here)."""
    return SBMVTrackObjective(cfg, model, seed)
