"""Reading a weights file: ``torch.load(weights_only=True)``, and every failure named with the file.

The one reader of the project's checkpoints (``sbmvtrack.models.checkpoint.load_checkpoint``, the registry's
``pretrained``) and of the official E-SpikeFormer ImageNet files. It lives here, below the top-level
``checkpoint`` module, so that the network package needs nothing above it; each caller passes the error
type it raises (``CheckpointError``, ``WeightsError``).

A file holding pickled code is refused as such, never with torch's advice to turn the check off.
"""

from __future__ import annotations

import os
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import torch


def _refusal(path: Path, err: Exception) -> str:
    """Why a weights-only load refused ``path``, without torch's advice to turn the check off."""
    found = re.search(r"GLOBAL ([\w.]+)", str(err))
    names = f" (it asks for {found.group(1)})" if found else ""
    return (f"{path}: refused: the file holds pickled code or objects other than weights{names}, so it was not "
            "loaded; only use checkpoints written by sbmvtrack or from a source you trust")


def _first_line(err: Exception) -> str:
    lines = [line for line in str(err).splitlines() if line.strip() and "weights_only" not in line]
    return lines[0].split(". This is an internal")[0] if lines else type(err).__name__


def _unreadable(path: Path, why: str) -> str:
    return f"{path}: cannot read checkpoint (not a torch file, or damaged: {why})"


def read_weights_file(path: str | os.PathLike, error: type[Exception],
                      map_location: str | torch.device = "cpu") -> Any:
    """What ``torch.load(path, weights_only=True)`` reads; a missing, foreign, damaged or code-holding
    file raises ``error`` naming it (an OSError while reading stays one)."""
    path = Path(path)
    if not path.is_file():
        raise error(f"checkpoint not found: {path}" if not path.exists() else
                    f"{path}: is not a file (a checkpoint .pt file is needed)")
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Detected pickle protocol")  # a plain pickle; refused below
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        if "Weights only load failed" in str(err):
            raise error(_refusal(path, err)) from err
        raise error(_unreadable(path, _first_line(err))) from err
    except OSError:
        raise
    except Exception as err:  # torch raises several types for a damaged or foreign file
        raise error(_unreadable(path, f"{type(err).__name__}: {_first_line(err)}")) from err


def read_checkpoint(path: str | os.PathLike, error: type[Exception],
                    map_location: str | torch.device = "cpu") -> dict:
    """An sbmvtrack checkpoint (training or inference format): a dict with the network state under ``model``."""
    state = read_weights_file(path, error, map_location)
    if not isinstance(state, dict) or not isinstance(state.get("model"), dict):
        raise error(f"{path}: not an sbmvtrack checkpoint (no 'model' entry)")
    return state
