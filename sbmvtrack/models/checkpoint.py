"""Checkpoint files: the on-disk format, atomic writing, discovery, and loading a network for inference.

A *training* checkpoint (``<run>/checkpoints/ckpt_e<epoch>_s<step>.pt``) holds everything needed to
continue bit for bit: ``model`` (the inference network only), ``objective`` (training-only parameters
such as the MVTM projection head, kept apart so that the network state has none of them),
``optimizer``, ``scheduler``, ``scaler`` (AMP), ``ranks`` (per-rank RNG and meter state), ``epoch``,
``step``, ``data_position`` and the resolved ``config`` as a plain dict.

An *inference* checkpoint (``<run>/model_final.pt``) holds ``model`` and ``config`` only.
:func:`load_inference_model` reads either kind. It lives here, outside ``sbmvtrack.training``, so that
the tracker, evaluation and profiling never import the trainer; the resume-only parts (RNG states,
pruning, newest-readable discovery) are in :mod:`sbmvtrack.training.checkpoint`.

Every file is written to a temp file in the same folder, fsynced, then renamed over the target
(``os.replace`` is atomic on POSIX), so a crash at any moment leaves either the old file or the new
one, never a truncated one. Temp names start with ``.`` and end in ``.tmp``; discovery ignores them.
"""

from __future__ import annotations

import dataclasses
import operator
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from sbmvtrack.foundation.config.coerce import flatten, to_dict
from sbmvtrack.foundation.config.loading import config_from_tree, derive
from sbmvtrack.foundation.config.schema import Config, ModelConfig
from sbmvtrack.foundation.errors import ConfigError, SbmvtrackError
from sbmvtrack.foundation.fileio import atomic_open

CHECKPOINT_DIR = "checkpoints"
FINAL_MODEL = "model_final.pt"
TRAIN_FORMAT = "sbmvtrack-train"
INFERENCE_FORMAT = "sbmvtrack-inference"
FORMAT_VERSION = 1
_NAME = re.compile(r"^ckpt_e(\d+)_s(\d+)\.pt$")


class CheckpointError(SbmvtrackError, RuntimeError):
    """A checkpoint is missing, unreadable or does not match the model; the message names the file."""


def checkpoint_path(run_dir: str | os.PathLike, epoch: int, step: int) -> Path:
    """Where the training checkpoint taken after ``step`` optimizer steps (in ``epoch``) goes."""
    return Path(run_dir) / CHECKPOINT_DIR / f"ckpt_e{epoch:04d}_s{step:09d}.pt"


def save_atomic(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save`` through a temp file in the target folder, fsync, then ``os.replace``."""
    with atomic_open(path, "wb") as f:
        torch.save(obj, f)
    return Path(path)


def list_checkpoints(run_dir: str | os.PathLike) -> list[Path]:
    """Training checkpoints of a run, oldest first (by step). Temp files are never listed."""
    folder = Path(run_dir) / CHECKPOINT_DIR
    if not folder.is_dir():
        return []
    found = []
    for p in folder.iterdir():
        m = _NAME.match(p.name)
        if m and p.is_file():
            found.append((int(m.group(2)), int(m.group(1)), p))
    return [p for _, _, p in sorted(found)]


def latest_checkpoint(run_dir: str | os.PathLike) -> Path | None:
    ckpts = list_checkpoints(run_dir)
    return ckpts[-1] if ckpts else None


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint with ``weights_only=True``; a bad file fails naming it, and a file holding
    pickled code is refused as such (never with advice to load it anyway). The reader is the network
    package's (models/checkpoint_file.py), shared with ``create_model(pretrained=...)``."""
    from sbmvtrack.models.checkpoint_file import read_checkpoint  # imported here: the model package is heavy

    return read_checkpoint(path, CheckpointError, map_location)


def save_inference_model(path: str | os.PathLike, model: nn.Module, cfg: Config, epoch: int = 0,
                         step: int = 0, averaged_steps: list[int] | None = None) -> Path:
    """Network weights and the resolved config only (no objective, optimizer or RNG state);
    ``averaged_steps``: the steps whose weights were averaged into ``model`` (:func:`average_states`)."""
    state = {"format": INFERENCE_FORMAT, "version": FORMAT_VERSION, "model": model.state_dict(),
             "config": to_dict(cfg), "epoch": epoch, "step": step}
    if averaged_steps:
        state["averaged_steps"] = list(averaged_steps)
    return save_atomic(state, path)


def average_states(states: Sequence[dict], paths: Sequence[Path]) -> dict:
    """One checkpoint state whose every floating-point tensor (weights and BatchNorm statistics) is the mean of
    those of ``states`` (read from ``paths``; several of one run, e.g. the epochs after its last learning-rate
    drop), with the first one's config; integer buffers (BatchNorm's batch counters) are the last one's. Every
    state must hold the first one's network, else it fails naming the file."""
    first, cfg = states[0], stored_config(states[0], paths[0])
    for state, path in zip(states[1:], paths[1:], strict=True):
        why = network_difference(state, path, first["model"], cfg.model)
        if why is not None:
            raise CheckpointError(f"{path}: another network than {paths[0]}'s{why}; only checkpoints of one "
                                  "network can be averaged")
    mean = {}
    for key, last in states[-1]["model"].items():
        # float64 sum: the mean of a few fp32 tensors does not depend on their order
        mean[key] = (torch.stack([s["model"][key].double() for s in states]).mean(0).to(last.dtype)
                     if last.is_floating_point() else last.clone())
    return {**first, "model": mean}


def write_inference_file(checkpoints: str | os.PathLike | Sequence[str | os.PathLike],
                         out: str | os.PathLike) -> Path:
    """The network and config of a training checkpoint (or run folder), or the mean of several
    (:func:`average_states`, which the file then names under ``averaged_steps``), written to ``out`` as an
    inference checkpoint. Epoch and step are the last checkpoint's."""
    sources = [checkpoints] if isinstance(checkpoints, (str, os.PathLike)) else list(checkpoints)
    if not sources:
        raise CheckpointError("no checkpoint given to write")
    paths = [resolve_checkpoint(c) for c in sources]
    states = [load_checkpoint(p) for p in paths]  # each file read once
    model, cfg = network_from_state(average_states(states, paths) if len(states) > 1 else states[0], paths[0])
    steps = [int(s.get("step", 0)) for s in states] if len(states) > 1 else None
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    return save_inference_model(out, model, cfg, int(states[-1].get("epoch", 0)), int(states[-1].get("step", 0)),
                                steps)


def ship_weights(checkpoints: str | os.PathLike | Sequence[str | os.PathLike], name: str | None = None) -> Path:
    """Maintainers (``make ship-release``): :func:`write_inference_file` into the shipped weights of tracker
    ``name`` (default: the release tracker) under ``sbmvtrack/weights/``; its sha256 is then pinned by hand
    in ``models/pretrained.py: SHIPPED``."""
    from sbmvtrack.models.pretrained import DEFAULT_TRACKER, WEIGHTS_DIR

    return write_inference_file(checkpoints, WEIGHTS_DIR / f"{name or DEFAULT_TRACKER}.pt")


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint file, or a run directory: its ``model_final.pt``, else its newest checkpoint."""
    path = Path(path)
    if path.is_dir():
        if (path / FINAL_MODEL).is_file():
            return path / FINAL_MODEL
        latest = latest_checkpoint(path)
        if latest is None:
            raise CheckpointError(f"{path}: run directory has neither {FINAL_MODEL} nor checkpoints/ckpt_*.pt")
        return latest
    return path


def stored_config(state: dict, path: str | os.PathLike) -> Config:
    """The checked config stored in the checkpoint ``state`` read from ``path``; a missing or bad one fails
    naming the file."""
    if not isinstance(state.get("config"), dict):
        raise CheckpointError(f"{path}: no config stored in the checkpoint; pass one explicitly")
    try:
        return config_from_tree(state["config"], f"{path} (stored config)")
    except ConfigError as err:
        raise CheckpointError(str(err)) from err


def load_inference_model(checkpoint_path: str | os.PathLike, cfg: Config | None = None,
                         map_location: str | torch.device = "cpu", strict: bool = True) -> tuple[nn.Module, Config]:
    """Rebuild the tracking network from a training or inference checkpoint (or a run directory).

    The config stored in the checkpoint is used unless ``cfg`` is given. The network is built without
    ``model.pretrained`` (every weight comes from the checkpoint, so the ImageNet file need not exist
    on this machine); the returned config is unchanged. The model is returned in eval mode on
    ``map_location``. The weights must match the network exactly: a missing, unexpected or wrongly
    shaped key fails naming the keys; ``strict=False`` loads a partial network, logging what it left out.
    """
    path = resolve_checkpoint(checkpoint_path)
    return network_from_state(load_checkpoint(path, map_location), path, cfg, map_location, strict)


def checkpoint_config(path: str | os.PathLike) -> Config:
    """The config stored in the checkpoint at ``path`` (or a run directory's), with no network built."""
    path = resolve_checkpoint(path)
    return stored_config(load_checkpoint(path), path)


def network_from_state(state: dict, path: str | os.PathLike, cfg: Config | None = None,
                       map_location: str | torch.device = "cpu", strict: bool = True) -> tuple[nn.Module, Config]:
    """:func:`load_inference_model` on a checkpoint ``state`` already read from ``path``."""
    from sbmvtrack.models import build_model  # imported here: the model package is heavy
    from sbmvtrack.models.weights import load_weights

    cfg = cfg if cfg is not None else stored_config(state, path)
    model = build_model(derive(cfg.model, {"pretrained": None}, "model"))
    problem = weights_mismatch(model.state_dict(), state["model"])
    if problem and strict:  # one line, not torch's line per tensor
        raise CheckpointError(f"{path}: weights do not match the network of this config ({problem})"
                              f"{config_difference(state.get('config'), cfg)}")
    load_weights(model, state["model"], strict, str(path))
    model.to(map_location)
    model.eval()
    return model, cfg


def network_difference(state: dict, path: str | os.PathLike, weights: dict, model_cfg: ModelConfig,
                       same: Callable[[ModelConfig, ModelConfig], bool] = operator.eq) -> str | None:
    """None when the checkpoint ``state`` (read from ``path``) holds the network of ``model_cfg``: stored model
    settings ``same`` as it, weights with exactly the keys and shapes of ``weights``. Else why not, as a
    message's tail: the first differing model key (:func:`config_difference`), or the keys."""
    stored = stored_config(state, path)
    problem = weights_mismatch(weights, state["model"])
    if same(stored.model, model_cfg) and not problem:
        return None
    return config_difference(state.get("config"), dataclasses.replace(stored, model=model_cfg)) or f" ({problem})"


def weights_mismatch(expected: dict, found: dict) -> str:
    """'' when ``found`` has exactly the keys and shapes of ``expected``, else one line naming the keys."""
    from sbmvtrack.models.weights import compare_state

    return compare_state(expected, found).describe()


def config_difference(stored: Any, cfg: Config) -> str:
    """'; it was trained with model.x=A, the config given has B (k model keys differ)', or '' if unknown."""
    if not isinstance(stored, dict) or not isinstance(stored.get("model"), dict):
        return "; the file stores no config to compare with"
    old, new = flatten(stored["model"], "model."), flatten(to_dict(cfg)["model"], "model.")
    differing = [k for k in new if k in old and old[k] != new[k]]
    if not differing:
        return ""
    k = differing[0]
    more = f"; {len(differing)} model keys differ" if len(differing) > 1 else ""
    return (f"; it was trained with {k}={old[k]!r}, the config given has {k}={new[k]!r}{more}: use the config it "
            "was trained with")
