"""Checkpointing and resume: what a training checkpoint holds, writing it, and continuing a run from it.

The file format, atomic writing, discovery and inference loading live in :mod:`sbmvtrack.models.checkpoint`;
this module adds what only training needs: the training checkpoint's contents (:meth:`Checkpointer.save`),
restoring a run from one (:meth:`Checkpointer.restore`), pruning, the newest *readable* training
checkpoint, and the RNG states. Rank 0 writes; every rank contributes its own RNG, step-meter and
``_extra_state`` entries (``ranks``), and every rank reads the file back on ``--resume``.
"""

from __future__ import annotations

import os
import random
import sys
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.loading import config_from_tree, save_config
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.fileio import remove_stale_temp_files
from sbmvtrack.models import checkpoint as ckpt
from sbmvtrack.training.distributed import DistInfo, all_gather_objects
from sbmvtrack.training.logger import StepMeter
from sbmvtrack.training.run_state import refuse_existing_run, resume_config_changes
from sbmvtrack.training.scale import BatchPlan
from sbmvtrack.training.schedule import WarmupStepSchedule
from sbmvtrack.training.seeding import rank_seed, seed_everything

# ----------------------------------------------------------------------------------------------
# What a checkpoint holds
# ----------------------------------------------------------------------------------------------


@dataclass
class RunProgress:
    """Where a run stands: the counters a checkpoint records besides the modules' states."""

    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0  # optimizer steps done in ``epoch``
    nan_total: int = 0
    overflow_total: int = 0
    first_log: dict | None = None  # {step, loss, r_ew} of the first / newest log line and validation pass
    last_log: dict | None = None
    last_val: dict | None = None

    def data_position(self, iters_per_epoch: int) -> dict:
        """The first batch not yet trained on; a finished epoch points at the next one."""
        if self.batch_in_epoch >= iters_per_epoch:
            return {"epoch": self.epoch + 1, "batch": 0}
        return {"epoch": self.epoch, "batch": self.batch_in_epoch}

    @classmethod
    def from_checkpoint(cls, state: dict) -> RunProgress:
        position = state["data_position"]
        return cls(int(state["step"]), int(position["epoch"]), int(position["batch"]),
                   int(state.get("nan_steps_total", 0)), int(state.get("overflow_steps_total", 0)),
                   state.get("first_log"), state.get("last_log"), state.get("last_val"))


@dataclass
class TrainingParts:
    """The stateful objects of a run; built by the trainer at each save / restore, so that a part
    swapped after construction (a test's GradScaler) is the one saved."""

    model: nn.Module
    objective: nn.Module
    optimizer: torch.optim.Optimizer
    schedule: WarmupStepSchedule
    scaler: torch.amp.GradScaler
    meter: StepMeter

    def modules(self) -> tuple[tuple[str, nn.Module], ...]:
        return ("model", self.model), ("objective", self.objective)

    def local_state(self) -> dict:
        """Per-rank module state that DDP does not synchronise: the ``_extra_state`` entries (e.g. the
        objective's mask generator). Parameters and buffers are rank 0's on every rank."""
        return {name: {k: v for k, v in module.state_dict().items() if k.endswith("_extra_state")}
                for name, module in self.modules()}

    def rank_state(self) -> dict:
        """What one rank adds to a checkpoint (``ranks[rank]``)."""
        return {"rng": capture_rng_state(), "meter": self.meter.state_dict(), "local_state": self.local_state()}


def checkpoint_state(parts: TrainingParts, progress: RunProgress, ranks: list[dict], plan: BatchPlan,
                     cfg: Config) -> dict:
    """The training checkpoint's dict (keys and their order are the file format: keep them)."""
    position = progress.data_position(plan.iters_per_epoch)
    return {
        "format": ckpt.TRAIN_FORMAT, "version": ckpt.FORMAT_VERSION,
        "model": parts.model.state_dict(), "objective": parts.objective.state_dict(),
        "optimizer": parts.optimizer.state_dict(), "scheduler": parts.schedule.state_dict(),
        "scaler": parts.scaler.state_dict(), "ranks": ranks,
        "epoch": position["epoch"], "step": progress.step, "data_position": position,
        "nan_steps_total": progress.nan_total, "overflow_steps_total": progress.overflow_total,
        "first_log": progress.first_log, "last_log": progress.last_log, "last_val": progress.last_val,
        "world_size": plan.processes, "global_batch": plan.global_batch, "config": to_dict(cfg),
    }


# ----------------------------------------------------------------------------------------------
# One run's checkpoints
# ----------------------------------------------------------------------------------------------


class Checkpointer:
    """The checkpoints of the run in ``run_dir``: finding the one to resume, restoring it, writing new ones."""

    def __init__(self, run_dir: Path, cfg: Config, info: DistInfo, plan: BatchPlan) -> None:
        self.run_dir, self.cfg, self.info, self.plan = run_dir, cfg, info, plan
        self.resumed_from: Path | None = None
        self.last: Path | None = None  # the newest one this run wrote or resumed from

    def find(self, resume: bool) -> tuple[Path, dict] | None:
        """The checkpoint ``--resume`` continues from; a fresh run refuses a folder that has some."""
        refuse_existing_run(self.run_dir, resume)
        loaded = load_latest(self.run_dir) if resume else None
        if loaded is None and resume and self.info.is_main:
            print(f"--resume: no checkpoint in {self.run_dir}; starting from scratch", file=sys.stderr)
        return loaded

    def newest_on_disk(self) -> Path | None:
        """The newest checkpoint file in the folder, readable or not (for messages)."""
        return ckpt.latest_checkpoint(self.run_dir)

    def prepare_folder(self) -> None:
        """Rank 0, once every rank has read its checkpoint: the folder, its config, no half-written save."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temp_files(self.run_dir / ckpt.CHECKPOINT_DIR)  # of a save killed half-way
        save_config(self.cfg, self.run_dir / "config.yaml")

    def save(self, parts: TrainingParts, progress: RunProgress) -> Path | None:
        """Collective: every rank contributes its RNG and meter state; rank 0 writes and prunes."""
        ranks = all_gather_objects(parts.rank_state(), self.info)
        if not self.info.is_main:
            return None
        state = checkpoint_state(parts, progress, ranks, self.plan, self.cfg)
        path = ckpt.save_atomic(state, ckpt.checkpoint_path(self.run_dir, state["epoch"], progress.step))
        prune_checkpoints(self.run_dir, self.cfg.train.keep_checkpoints)
        self.last = path
        return path

    def save_final_model(self, model: nn.Module, progress: RunProgress) -> Path:
        """``model_final.pt``: the network and config only, for tracking."""
        epoch = progress.data_position(self.plan.iters_per_epoch)["epoch"]
        return ckpt.save_inference_model(self.run_dir / ckpt.FINAL_MODEL, model, self.cfg, epoch, progress.step)

    def restore(self, path: Path, state: dict, parts: TrainingParts) -> RunProgress:
        """Load ``state`` (read from ``path``) into ``parts`` and this rank's RNGs; the run's progress."""
        self._warn_config_changes(path, state)
        self._check_weights_fit(path, state, parts)
        try:
            parts.model.load_state_dict(state["model"])
            parts.objective.load_state_dict(state["objective"])
            parts.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError) as err:
            raise ckpt.CheckpointError(f"{path}: does not match the network / objective of this config: {err}") from err
        parts.schedule.load_state_dict(state["scheduler"])
        if state.get("scaler"):
            parts.scaler.load_state_dict(state["scaler"])
        progress = RunProgress.from_checkpoint(state)
        self._restore_rank(path, state["ranks"], parts, progress.step)
        self.resumed_from = self.last = path
        return progress

    def _warn_config_changes(self, path: Path, state: dict) -> None:
        saved = state.get("config", {})
        # a checkpoint written before a config key moved compares in today's layout
        if isinstance(saved, dict) and saved:
            saved = to_dict(config_from_tree(saved, str(path), validate=False))
        changed = resume_config_changes(to_dict(self.cfg), saved)
        if changed and self.info.is_main:
            print(f"warning: resuming {path.name} with a config that differs in: {', '.join(changed)}",
                  file=sys.stderr)

    def _check_weights_fit(self, path: Path, state: dict, parts: TrainingParts) -> None:
        for name, module in parts.modules():
            problem = ckpt.weights_mismatch(module.state_dict(), state.get(name) or {})
            if problem:  # one line, not torch's line per tensor
                raise ckpt.CheckpointError(f"{path}: its {name} does not fit this config ({problem})"
                                           f"{ckpt.config_difference(state.get('config'), self.cfg)}")

    def _restore_rank(self, path: Path, ranks: list[dict], parts: TrainingParts, step: int) -> None:
        """This rank's RNGs, ``_extra_state`` and meter, so the run continues bit for bit."""
        if len(ranks) != self.info.world_size:  # a different world size cannot replay the same per-rank streams
            if self.info.is_main:
                print(f"warning: {path.name} was written by {len(ranks)} processes, this run has "
                      f"{self.info.world_size}: training continues, but not bit-exactly", file=sys.stderr)
            seed = rank_seed(self.cfg.train.seed + step, self.info.rank)
            seed_everything(seed)
            if hasattr(parts.objective, "set_seed"):
                parts.objective.set_seed(seed)
            return
        mine = ranks[self.info.rank]
        restore_rng_state(mine["rng"])
        for name, module in parts.modules():
            if mine["local_state"][name]:
                module.load_state_dict(mine["local_state"][name], strict=False)
        if mine.get("meter"):
            parts.meter.load_state_dict(mine["meter"])


# ----------------------------------------------------------------------------------------------
# Pruning and discovery for resuming
# ----------------------------------------------------------------------------------------------


def prune_checkpoints(run_dir: str | os.PathLike, keep: int) -> None:
    """Keep only the ``keep`` newest training checkpoints (``keep <= 0`` keeps all)."""
    if keep <= 0:
        return
    for p in ckpt.list_checkpoints(run_dir)[:-keep]:
        p.unlink(missing_ok=True)


def load_latest(run_dir: str | os.PathLike, map_location: str | torch.device = "cpu") -> tuple[Path, dict] | None:
    """The newest readable training checkpoint of a run, or None when there is none.

    Atomic writes mean the newest file is always whole; an unreadable one (disk damage, a foreign
    file) is reported and the next older one is used instead.
    """
    for path in reversed(ckpt.list_checkpoints(run_dir)):
        try:
            state = ckpt.load_checkpoint(path, map_location)
        except ckpt.CheckpointError as err:
            warnings.warn(f"skipping unreadable checkpoint: {err}", stacklevel=2)
            continue
        if state.get("format") != ckpt.TRAIN_FORMAT:
            warnings.warn(f"skipping {path}: not a training checkpoint", stacklevel=2)
            continue
        return path, state
    return None


# ----------------------------------------------------------------------------------------------
# RNG states (kept to plain types so that weights_only loading accepts them)
# ----------------------------------------------------------------------------------------------


def capture_rng_state() -> dict:
    """The python, numpy, torch (and CUDA) global RNG states, as plain types and tensors."""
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
    """Set the global RNGs to a :func:`capture_rng_state` result (CUDA only with as many GPUs)."""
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
