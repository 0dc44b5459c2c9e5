"""A second training stage: the network starts from a project checkpoint (``train.init_from``).

Only the network's weights are taken (BatchNorm statistics included); the optimizer, the schedule and the
step start afresh, so the stage is its own deterministic, resumable run. The checkpoint must hold this
config's network: the same model settings (an ImageNet ``pretrained`` path and ``firing_init`` aside, which
only say how a first stage began) and exactly its keys and shapes, else the error names the file and the
first difference.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from torch import nn

from sbmvtrack.foundation.config.schema import ModelConfig
from sbmvtrack.foundation.errors import TrainingError
from sbmvtrack.models.checkpoint import (
    config_difference,
    load_checkpoint,
    resolve_checkpoint,
    stored_config,
    weights_mismatch,
)
from sbmvtrack.models.pretrained import file_sha256
from sbmvtrack.models.weights import load_weights


def _network_settings(model_cfg: ModelConfig) -> ModelConfig:
    return replace(model_cfg, pretrained=None, firing_init=False)


def start_from_checkpoint(model: nn.Module, checkpoint: str | Path, model_cfg: ModelConfig) -> dict:
    """Load every weight of ``model`` from ``checkpoint``; return what was loaded (path, sha256, epoch, step)."""
    path = resolve_checkpoint(checkpoint)
    if not path.is_file():
        raise TrainingError(f"train.init_from: {path}: no such checkpoint")
    state = load_checkpoint(path)
    stored = stored_config(state, path)
    problem = weights_mismatch(model.state_dict(), state["model"])
    if _network_settings(stored.model) != _network_settings(model_cfg) or problem:
        why = config_difference(state.get("config"), replace(stored, model=model_cfg)) or f" ({problem})"
        raise TrainingError(f"train.init_from: {path} holds another network than this config's{why}")
    load_weights(model, state["model"], True, str(path))
    info = {"path": str(path), "sha256": file_sha256(path), "epoch": int(state.get("epoch", 0)),
            "step": int(state.get("step", 0))}
    print(f"training starts from {path} (step {info['step']}, sha256 {info['sha256'][:16]}...)", file=sys.stderr)
    return info
