"""A run directory's state across sessions: refusing to overwrite a run, the config keys a resume may
change, and the parameter fingerprint that shows DDP ranks ended with the same weights."""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch
from torch import nn

from sbmvtrack.foundation.errors import TrainingError
from sbmvtrack.foundation.identity import diff_keys
from sbmvtrack.models import checkpoint as ckpt

# Config keys that may differ between a checkpoint and the run resuming it without a warning.
RESUME_FREE_KEYS = ("name", "train.max_steps", "train.max_minutes", "train.epochs", "train.device", "train.log_every",
                    "train.ckpt_every_epochs", "train.ckpt_every_minutes", "train.keep_checkpoints",
                    "train.tensorboard", "train.max_nan_steps", "data.num_workers", "data.persistent_workers",
                    "data.prefetch_factor", "train.compile", "train.compile_backend", "train.compile_mode",
                    "train.deterministic")


def refuse_existing_run(run_dir: Path, resume: bool) -> None:
    """A fresh run (no ``--resume``) never writes over the checkpoints of another."""
    found = ckpt.latest_checkpoint(run_dir)
    if found is not None and not resume:
        raise TrainingError(f"{run_dir} already holds checkpoints (newest: {found.name}); pass --resume "
                            "to continue that run, or choose another --output")


def resume_config_changes(config: dict, saved: dict) -> list[str]:
    """The keys of ``config`` that differ from the checkpoint's ``saved`` config and matter on resume."""
    return [k for k in diff_keys(config, saved) if not k.startswith(RESUME_FREE_KEYS)]


def parameter_fingerprint(module: nn.Module) -> str:
    """SHA-256 over every parameter: equal on every rank when DDP keeps the weights in sync.

    Buffers are left out: BatchNorm running statistics are updated from each rank's own batch and
    re-broadcast from rank 0 at the next forward, so they legitimately differ after the last step.
    """
    h = hashlib.sha256()
    for name, tensor in sorted(module.named_parameters()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()
