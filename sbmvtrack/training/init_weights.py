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
from sbmvtrack.models.checkpoint import load_checkpoint, network_difference, resolve_checkpoint
from sbmvtrack.models.pretrained import file_sha256
from sbmvtrack.models.weights import load_weights


def _same_network(a: ModelConfig, b: ModelConfig) -> bool:
    def network(m: ModelConfig) -> ModelConfig:
        return replace(m, pretrained=None, firing_init=False)

    return network(a) == network(b)


def start_from_checkpoint(model: nn.Module, checkpoint: str | Path, model_cfg: ModelConfig) -> None:
    """Load every weight of ``model`` from ``checkpoint``, printing its step and sha256 (what the stage began from)."""
    path = resolve_checkpoint(checkpoint)
    if not path.is_file():
        raise TrainingError(f"train.init_from: {path}: no such checkpoint")
    state = load_checkpoint(path)
    why = network_difference(state, path, model.state_dict(), model_cfg, _same_network)
    if why is not None:
        raise TrainingError(f"train.init_from: {path} holds another network than this config's{why}")
    load_weights(model, state["model"], True, str(path))
    print(f"training starts from {path} (step {int(state.get('step', 0))}, sha256 {file_sha256(path)[:16]}...)",
          file=sys.stderr)
