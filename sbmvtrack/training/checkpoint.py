"""Training checkpoints: resume-only parts on top of :mod:`sbmvtrack.checkpoint`.

The file format, atomic writing, discovery and inference loading live in :mod:`sbmvtrack.checkpoint`
(re-exported here, so ``training.checkpoint.X`` keeps working); this module adds what only resuming
needs: pruning, the newest *readable* training checkpoint, and RNG states.
"""

from __future__ import annotations

import os
import random
import warnings
from pathlib import Path

import numpy as np
import torch

from sbmvtrack.checkpoint import (  # noqa: F401  (re-exported: the format and inference loading)
    CHECKPOINT_DIR,
    FINAL_MODEL,
    FORMAT_VERSION,
    INFERENCE_FORMAT,
    TRAIN_FORMAT,
    CheckpointError,
    checkpoint_path,
    config_difference,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    load_inference_model,
    resolve_checkpoint,
    save_atomic,
    save_inference_model,
    weights_mismatch,
)

# ----------------------------------------------------------------------------------------------
# Pruning and discovery for resuming
# ----------------------------------------------------------------------------------------------


def prune_checkpoints(run_dir: str | os.PathLike, keep: int) -> None:
    """Keep only the ``keep`` newest training checkpoints (``keep <= 0`` keeps all)."""
    if keep <= 0:
        return
    for p in list_checkpoints(run_dir)[:-keep]:
        p.unlink(missing_ok=True)


def load_latest(run_dir: str | os.PathLike, map_location: str | torch.device = "cpu") -> tuple[Path, dict] | None:
    """The newest readable training checkpoint of a run, or None when there is none.

    Atomic writes mean the newest file is always whole; an unreadable one (disk damage, a foreign
    file) is reported and the next older one is used instead.
    """
    for path in reversed(list_checkpoints(run_dir)):
        try:
            state = load_checkpoint(path, map_location)
        except CheckpointError as err:
            warnings.warn(f"skipping unreadable checkpoint: {err}", stacklevel=2)
            continue
        if state.get("format") != TRAIN_FORMAT:
            warnings.warn(f"skipping {path}: not a training checkpoint", stacklevel=2)
            continue
        return path, state
    return None


# ----------------------------------------------------------------------------------------------
# RNG states (kept to plain types so that weights_only loading accepts them)
# ----------------------------------------------------------------------------------------------


def capture_rng_state() -> dict:
    np_state = np.random.get_state(legacy=False)
    state = {
        "python": random.getstate(),
        "numpy": {
            "bit_generator": np_state["bit_generator"],
            "key": [int(k) for k in np_state["state"]["key"]],
            "pos": int(np_state["state"]["pos"]),
            "has_gauss": int(np_state["has_gauss"]),
            "gauss": float(np_state["gauss"]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng_state(state: dict) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    n = state["numpy"]
    np.random.set_state({
        "bit_generator": n["bit_generator"],
        "state": {"key": np.asarray(n["key"], dtype=np.uint32), "pos": n["pos"]},
        "has_gauss": n["has_gauss"],
        "gauss": n["gauss"],
    })
    torch.set_rng_state(state["torch"].cpu())
    if "cuda" in state and torch.cuda.is_available():
        cuda_states = [s.cpu() for s in state["cuda"]]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda_states)
