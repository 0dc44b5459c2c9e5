"""Scaled lambda_EWSB: the lambda at which the EWSB gradient is a fixed fraction of the tracking loss's at
step 0 of one calibration run (a training-side measurement, cached under its identity)."""

from __future__ import annotations

from pathlib import Path

import torch

from sbmvtrack.apps.experiments import TRAIN_THREADS, CacheCheck, json_cache, training_identity
from sbmvtrack.apps.study.plan import CALIBRATION_VARIANT, Plan, StudyError, variant_config
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.runtime import threads_for
from sbmvtrack.training.batches import epoch_batches
from sbmvtrack.training.components import build_components
from sbmvtrack.training.distributed import DistInfo
from sbmvtrack.training.seeding import rank_seed, seed_everything

LAMBDA_FILE = "ewsb_lambda.json"
def gradient_norms(cfg: Config) -> dict[str, float]:
    """||grad L_track|| and ||grad L_EWSB|| (lambda 1) over the network's parameters at step 0.

    The network, its firing-band init and the first training batch are exactly those of a training run
    of ``cfg`` (same seeds); nothing is trained.
    """

    seed_everything(cfg.train.seed)
    info = DistInfo(rank=0, world_size=1, local_rank=0, device=torch.device(cfg.train.device))
    comps = build_components(cfg, None, info, cfg.train.batch_size)
    seed_everything(rank_seed(cfg.train.seed, 0))
    comps.objective.set_seed(rank_seed(cfg.train.seed, 0))
    batch = next(iter(epoch_batches(comps.loader, comps.dataset, 0, 0)))
    track, ewsb, _ = comps.objective.loss_terms(comps.model, batch)
    params = [p for p in comps.model.parameters() if p.requires_grad]

    def norm(loss: torch.Tensor) -> float:
        grads = torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)
        return float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads if g is not None)))

    return {"track": norm(track.total), "ewsb": norm(ewsb.total)}


def calibrated_lambda(plan: Plan, data_root: Path, out: Path, extra: tuple[str, ...] = ()) -> tuple[dict, CacheCheck]:
    """The scaled lambda_EWSB, cached in ``out/ewsb_lambda.json`` under the calibration run's identity;
    ``extra``: the runs' extra overrides."""
    cfg = variant_config(plan, plan.variants[CALIBRATION_VARIANT], data_root, 0, extra, ewsb_weight=1.0)
    lambda_paper = load_config(plan.recipe).loss.ewsb.weight
    identity = {**training_identity(cfg), "fraction": plan.ewsb_grad_fraction, "lambda_paper": lambda_paper}

    def calibrate() -> dict:
        with threads_for(TRAIN_THREADS):
            norms = gradient_norms(cfg)
        if not norms["ewsb"] > 0:
            raise StudyError("EWSB has no gradient at step 0 (every rate at its target?): cannot scale lambda")
        return {"fraction": plan.ewsb_grad_fraction, "grad_norm_track": norms["track"],
                "grad_norm_ewsb": norms["ewsb"],
                "lambda_scaled": plan.ewsb_grad_fraction * norms["track"] / norms["ewsb"],
                "lambda_paper": lambda_paper,
                "calibrated_on": f"variant '{CALIBRATION_VARIANT}', seed 0, first training batch, step 0"}

    return json_cache(out / LAMBDA_FILE, identity, "ewsb lambda", calibrate)
