"""The generic trainer (its command is :mod:`sbmvtrack.commands.train`). An objective, a model and a
data loader go in; checkpoints, ``train_log.jsonl`` (+ ``val_log.jsonl``), ``config.yaml``, ``summary.json`` and
``model_final.pt`` come out.

Scale (details in training/scale.py). ``train.batch_size`` is per process; under ``torchrun`` with W
processes (NCCL on GPU, gloo on CPU, one or more nodes) the global batch of one optimizer step is
``batch_size x W x accum_steps``, printed at the start and logged with every line. An epoch is
``data.pairs_per_epoch // global batch`` steps. LR rule: none by default (``train.lr_scaling``).
BatchNorm statistics are per process and per canvas-orientation sub-batch unless ``train.sync_bn``
(global statistics; training/syncbn.py). ``train.accum_steps`` sums the gradients of that many
micro-batches (DDP all-reduces once, on the last) before each step; for losses that are means over
the batch's samples this equals one batch of ``accum_steps x batch_size`` (BatchNorm aside); losses
normalized per batch (the focal loss by its positive count, EWSB's budget of the batch's rate, the
MVTM contrastive term) are approximated, as in every accumulating trainer.

Host syncs. A step that does not log never waits for the device: the objective's statistics, the
finite checks and the NaN / overflow counters stay on the device (training/logger.py StepMeter), a
NaN step is skipped by the fused AdamW kernel's own device flag (training/optim.py), and the loss
scale is GradScaler's business. Every ``train.log_every`` steps (and at the last step) one copy brings
the interval's statistics to the host. Checkpoints and validation passes sync as well (rarely).

Precision. ``train.amp``: 'off' (fp32), 'bf16' (autocast; CPU or CUDA) or 'fp16' (CUDA autocast with a
GradScaler). Gradients are clipped to ``train.grad_clip`` (total norm, after unscaling). NI-LIF
neurons quantize in fp32 under autocast (models/neuron.py).

Faults. Checkpoints are written atomically every ``ckpt_every_epochs`` epochs and/or
``ckpt_every_minutes`` minutes and at the end; ``--resume`` continues from the newest one. A step
whose loss or gradient norm is NaN/Inf (on any rank) is skipped on every rank and counted. Under fp16
a step whose gradients overflow (finite loss) is an *overflow* step: skipped, counted apart, and the
scaler lowers its scale; it never stops the run. ``max_nan_steps`` NaN steps in a row stop it (checked
at log steps). SIGTERM/SIGINT save a checkpoint at the end of the current step and stop (a second
signal stops at once); ``max_steps`` / ``max_minutes`` end a run early with a final checkpoint and
``model_final.pt``; ``--resume`` with a larger limit continues it. In one process these host-side
conditions are checked every step; under DDP, rank 0's clocks and every rank's signals are agreed on
at log steps (the one collective that reads on the host), so a stop there waits for the next log step.

Determinism. Every draw of a step comes from state the checkpoint holds: the global python / numpy /
torch RNGs (seeded per rank) and the ``_extra_state`` of the model and objective (the objective's
mask / layout generator, reseeded per rank through ``set_seed``), both kept per rank. Data items are a
function of (seed, epoch, index), the epoch travelling with each index to the (persistent) loader
workers; they are fetched with the global RNGs isolated, and a resumed epoch starts its sampler at
the first undone batch. So on CPU, with the same thread count, a resumed run is bit for bit the run
that was never stopped. ``train.deterministic`` asks for deterministic kernels on GPUs too.

This module is the loop (:class:`Trainer`, :func:`train`). Its parts live beside it in training/:
components.py (model, objective and data from the config), seeding.py (seeds, RNG isolation),
batches.py (an epoch's batches from a resume position), run_state.py (run-folder refusal, resume
config differences, rank fingerprints), checkpoint.py (resume-only checkpoint parts), summary.py (the
printed summary) and command.py (``sbmvtrack train``).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch import nn
from tqdm import tqdm

from sbmvtrack import checkpoint as ckpt
from sbmvtrack.config.coerce import to_dict
from sbmvtrack.config.errors import ConfigError
from sbmvtrack.config.loading import config_from_tree, save_config
from sbmvtrack.config.schema import Config
from sbmvtrack.fileio import remove_stale_temp_files, write_text_atomic
from sbmvtrack.losses.objective import STAT_KEYS
from sbmvtrack.training import checkpoint as resume_ckpt
from sbmvtrack.training import distributed as ddp
from sbmvtrack.training import scale
from sbmvtrack.training.batches import epoch_batches, release_workers, to_device
from sbmvtrack.training.components import ComponentsFactory, build_components
from sbmvtrack.training.errors import TrainingError
from sbmvtrack.training.logger import VAL_LOG_NAME, StepMeter, TrainLog
from sbmvtrack.training.optim import build_optimizer, step_unless
from sbmvtrack.training.run_state import parameter_fingerprint, refuse_existing_run, resume_config_changes
from sbmvtrack.training.schedule import BACKBONE_GROUP, HEAD_GROUP, WarmupStepSchedule
from sbmvtrack.training.seeding import isolated_rng, rank_seed, seed_everything, shared_seed
from sbmvtrack.training.summary import format_summary


class _ObjectiveStep(nn.Module):
    """Model + objective as one module, so DDP synchronises the objective's parameters too."""

    def __init__(self, model: nn.Module, objective: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.objective = objective

    def forward(self, batch: dict) -> tuple[torch.Tensor, dict]:
        return self.objective(self.model, batch)


class Trainer:
    """One training run in ``run_dir``; :meth:`run` trains to the end (or ``max_steps``)."""

    def __init__(self, cfg: Config, run_dir: str | Path, *, resume: bool = False, paths_file: str | None = None,
                 factory: ComponentsFactory = build_components, info: ddp.DistInfo | None = None) -> None:
        self.cfg = cfg
        self.tc = cfg.train
        self.run_dir = Path(run_dir)
        self.info = info or ddp.setup(self.tc.device)
        self.device = self.info.device
        self._check_settings()
        self.plan = scale.plan_batches(self.tc, cfg.data.pairs_per_epoch, self.info.world_size)
        self.batch_per_rank = self.tc.batch_size
        self.global_batch = self.plan.global_batch
        self.iters_per_epoch = self.plan.iters_per_epoch
        total = self.iters_per_epoch * self.tc.epochs
        self.total_steps = min(total, self.tc.max_steps) if self.tc.max_steps is not None else total

        # Same init on every rank (DDP also broadcasts rank 0's weights), then per-rank training randomness.
        seed_everything(self.tc.seed)
        comps = factory(cfg, paths_file, self.info, self.batch_per_rank)
        self.model = self._prepare_model(comps.model)
        self.objective = comps.objective.to(self.device)
        self.dataset, self.loader, self.val_loader = comps.dataset, comps.loader, comps.val_loader
        if self.loader.generator is None:  # worker base seeds from a private stream, not the global one
            self.loader.generator = torch.Generator().manual_seed(self.tc.seed)
        seed_everything(rank_seed(self.tc.seed, self.info.rank))
        if hasattr(self.objective, "set_seed"):  # its own mask / layout generator, different on every rank
            self.objective.set_seed(rank_seed(self.tc.seed, self.info.rank))
        if self.synced_bn and hasattr(self.objective, "share_orientations"):
            self.objective.share_orientations(shared_seed(self.tc.seed))  # same sub-batches on every rank

        self.optimizer = build_optimizer(self.model, self.objective, self.tc, self.plan.lr_factor)
        self.schedule = WarmupStepSchedule(self.optimizer, self.iters_per_epoch, self.tc.warmup_epochs,
                                           self.tc.lr_drop_epoch, self.tc.lr_gamma)
        self.amp_dtype = {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}[self.tc.amp]
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.tc.amp == "fp16")
        if self.tc.compile:
            scale.compile_regions(self.model, self.tc.compile_backend, self.tc.compile_mode)
        self.step_module: nn.Module = _ObjectiveStep(self.model, self.objective)
        if self.info.distributed:
            self.step_module = nn.parallel.DistributedDataParallel(
                self.step_module, device_ids=[self.device.index] if self.device.type == "cuda" else None,
                find_unused_parameters=self.tc.ddp_find_unused_parameters)
        self.params = [p for g in self.optimizer.param_groups for p in g["params"]]

        self.step = 0
        self.epoch = 0
        self.batch_in_epoch = 0
        self.nan_total = 0
        self.overflow_total = 0
        self.meter = StepMeter(self.device)
        self.first_log: dict | None = None
        self.last_log: dict | None = None
        self.last_val: dict | None = None
        self._stop_signal = False
        self.resumed_from: Path | None = None
        self.last_checkpoint: Path | None = None  # the newest one this run wrote or resumed from
        self._prepare_run_dir(resume)
        if self.info.is_main:
            print(f"training {cfg.name}: {self.plan.describe(self.tc)}", file=sys.stderr)

    # -- setup ---------------------------------------------------------------------------------

    @property
    def synced_bn(self) -> bool:
        return self.tc.sync_bn and self.info.distributed

    def _prepare_model(self, model: nn.Module) -> nn.Module:
        if self.synced_bn:
            from sbmvtrack.training.syncbn import convert_sync_batchnorm

            model = convert_sync_batchnorm(model, self.device)
        elif self.tc.sync_bn and self.info.is_main:
            print("train.sync_bn: one process, so BatchNorm already sees the whole batch; nothing converted",
                  file=sys.stderr)
        model = model.to(self.device)
        if self.tc.channels_last:
            scale.to_channels_last(model)
        return model

    def _check_settings(self) -> None:
        """What the config cannot check when it loads: the settings that depend on the device or the
        number of processes (every value's own range is checked by config/schema.py)."""
        tc = self.tc
        if tc.amp == "fp16" and self.device.type != "cuda":
            raise ConfigError("train.amp='fp16' needs CUDA; use 'bf16' or 'off' on CPU")
        data = self.cfg.data
        if data.val_datasets and data.val_pairs < tc.batch_size * self.info.world_size:
            raise ConfigError(f"data.val_pairs={data.val_pairs} is smaller than one batch over all processes "
                              f"({tc.batch_size} x {self.info.world_size})")

    def _prepare_run_dir(self, resume: bool) -> None:
        refuse_existing_run(self.run_dir, resume)
        loaded = resume_ckpt.load_latest(self.run_dir) if resume else None
        if loaded is not None:
            self._restore(*loaded)
        elif resume and self.info.is_main:
            print(f"--resume: no checkpoint in {self.run_dir}; starting from scratch", file=sys.stderr)
        ddp.barrier(self.info)  # every rank has read the checkpoint before rank 0 may prune it
        if self.info.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            remove_stale_temp_files(self.run_dir / ckpt.CHECKPOINT_DIR)  # of a save killed half-way
            save_config(self.cfg, self.run_dir / "config.yaml")
            resume_step = self.step if loaded else None
            self.log = TrainLog(self.run_dir, resume_step, self.tc.tensorboard)
            self.val_log = (TrainLog(self.run_dir, resume_step, self.tc.tensorboard, VAL_LOG_NAME, "val")
                            if self.val_loader is not None else None)

    def _restore(self, path: Path, state: dict) -> None:
        saved = state.get("config", {})
        # a checkpoint written before a config key moved compares in today's layout
        if isinstance(saved, dict) and saved:
            saved = to_dict(config_from_tree(saved, str(path), validate=False))
        changed = resume_config_changes(to_dict(self.cfg), saved)
        if changed and self.info.is_main:
            print(f"warning: resuming {path.name} with a config that differs in: {', '.join(changed)}",
                  file=sys.stderr)
        for name, module in (("model", self.model), ("objective", self.objective)):
            problem = ckpt.weights_mismatch(module.state_dict(), state.get(name) or {})
            if problem:  # one line, not torch's line per tensor
                raise ckpt.CheckpointError(f"{path}: its {name} does not fit this config ({problem})"
                                           f"{ckpt.config_difference(state.get('config'), self.cfg)}")
        try:
            self.model.load_state_dict(state["model"])
            self.objective.load_state_dict(state["objective"])
            self.optimizer.load_state_dict(state["optimizer"])
        except (RuntimeError, ValueError, KeyError) as err:
            raise ckpt.CheckpointError(f"{path}: does not match the network / objective of this config: {err}") from err
        self.schedule.load_state_dict(state["scheduler"])
        if state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        self.step = int(state["step"])
        self.epoch = int(state["data_position"]["epoch"])
        self.batch_in_epoch = int(state["data_position"]["batch"])
        self.nan_total = int(state.get("nan_steps_total", 0))
        self.overflow_total = int(state.get("overflow_steps_total", 0))
        self.first_log, self.last_log = state.get("first_log"), state.get("last_log")
        self.last_val = state.get("last_val")
        ranks = state["ranks"]
        if len(ranks) == self.info.world_size:
            mine = ranks[self.info.rank]
            resume_ckpt.restore_rng_state(mine["rng"])
            for name, module in (("model", self.model), ("objective", self.objective)):
                if mine["local_state"][name]:
                    module.load_state_dict(mine["local_state"][name], strict=False)
            if mine.get("meter"):
                self.meter.load_state_dict(mine["meter"])
        else:  # a different world size cannot replay the same per-rank streams
            if self.info.is_main:
                print(f"warning: {path.name} was written by {len(ranks)} processes, this run has "
                      f"{self.info.world_size}: training continues, but not bit-exactly", file=sys.stderr)
            seed_everything(rank_seed(self.tc.seed + self.step, self.info.rank))
            if hasattr(self.objective, "set_seed"):
                self.objective.set_seed(rank_seed(self.tc.seed + self.step, self.info.rank))
        self.resumed_from = self.last_checkpoint = path

    # -- one step ------------------------------------------------------------------------------

    def _autocast(self) -> contextlib.AbstractContextManager:
        return torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.amp_dtype is not None)

    def _device_batch(self, batch: Any) -> Any:
        batch = to_device(batch, self.device)
        return scale.channels_last_batch(batch) if self.tc.channels_last and isinstance(batch, dict) else batch

    def compute_gradients(self, batches: list[dict]) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward and backward of one optimizer step's micro-batches (no host sync).

        The gradient of each micro-batch's loss / ``len(batches)`` is accumulated in ``.grad``; under
        DDP the ranks all-reduce once, in the last backward. Returns the mean loss and the mean stats
        vector (``self.meter.keys`` order), both on the device.
        """
        n = len(batches)
        loss_sum = stats_sum = None
        for i, batch in enumerate(batches):
            skip_sync = self.info.distributed and i < n - 1
            with self.step_module.no_sync() if skip_sync else contextlib.nullcontext():
                with self._autocast():
                    loss, stats = self.step_module(self._device_batch(batch))
                loss = loss.float()
                self.scaler.scale(loss / n if n > 1 else loss).backward()
            vec = self.meter.stats_vector(stats)
            loss = loss.detach()
            loss_sum = loss if loss_sum is None else loss_sum + loss
            stats_sum = vec if stats_sum is None else stats_sum + vec
        return (loss_sum / n, stats_sum / n) if n > 1 else (loss_sum, stats_sum)

    def _train_step(self, batches: list[dict]) -> None:
        self.schedule.apply(self.step)
        loss, stats_vec = self.compute_gradients(batches)
        self.scaler.unscale_(self.optimizer)
        clip = self.tc.grad_clip if self.tc.grad_clip > 0 else math.inf
        grad_norm = torch.nn.utils.clip_grad_norm_(self.params, clip)
        loss_finite = torch.isfinite(loss)
        if self.info.distributed:  # a NaN loss on any rank skips the step on every rank (a device collective)
            bad = ddp.all_reduce_((~loss_finite).to(torch.float32).reshape(1), self.info, op="max")
            loss_finite = bad.reshape(()) == 0
        ok = self.meter.add(stats_vec, loss_finite, torch.isfinite(grad_norm), grad_norm, self.scaler.is_enabled())
        step_unless(self.optimizer, ~ok)
        self.scaler.update()  # fp16: lowers the scale after an overflow, from unscale_'s own device check
        self.optimizer.zero_grad(set_to_none=True)

    # -- host-side conditions (clocks, signals) --------------------------------------------------

    def _host_flags(self) -> list[float]:
        """[checkpoint due, stop signal, time up]: rank 0's clocks, any rank's signal."""
        now = time.monotonic()
        due = self.tc.ckpt_every_minutes > 0 and now - self._last_ckpt >= 60 * self.tc.ckpt_every_minutes
        time_up = self.tc.max_minutes is not None and now - self._started >= 60 * self.tc.max_minutes
        return [float(due and self.info.is_main), float(self._stop_signal), float(time_up and self.info.is_main)]

    def _apply_host_flags(self, flags: list[float]) -> None:
        self._ckpt_due, self._stop_requested, self._time_up = (bool(f) for f in flags[:3])

    # -- checkpoints and logs ------------------------------------------------------------------

    def _data_position(self) -> dict:
        if self.batch_in_epoch >= self.iters_per_epoch:
            return {"epoch": self.epoch + 1, "batch": 0}
        return {"epoch": self.epoch, "batch": self.batch_in_epoch}

    def _local_state(self) -> dict:
        """Per-rank module state that DDP does not synchronise: the ``_extra_state`` entries (e.g. the
        objective's mask generator). Parameters and buffers are rank 0's on every rank."""
        return {name: {k: v for k, v in module.state_dict().items() if k.endswith("_extra_state")}
                for name, module in (("model", self.model), ("objective", self.objective))}

    def save_checkpoint(self) -> Path | None:
        """Collective: every rank contributes its RNG and meter state; rank 0 writes."""
        ranks = ddp.all_gather_objects({"rng": resume_ckpt.capture_rng_state(), "meter": self.meter.state_dict(),
                                        "local_state": self._local_state()}, self.info)
        path = None
        if self.info.is_main:
            position = self._data_position()
            state = {
                "format": ckpt.TRAIN_FORMAT, "version": ckpt.FORMAT_VERSION,
                "model": self.model.state_dict(), "objective": self.objective.state_dict(),
                "optimizer": self.optimizer.state_dict(), "scheduler": self.schedule.state_dict(),
                "scaler": self.scaler.state_dict(), "ranks": ranks,
                "epoch": position["epoch"], "step": self.step, "data_position": position,
                "nan_steps_total": self.nan_total, "overflow_steps_total": self.overflow_total,
                "first_log": self.first_log, "last_log": self.last_log, "last_val": self.last_val,
                "world_size": self.info.world_size, "global_batch": self.global_batch, "config": to_dict(self.cfg),
            }
            path = ckpt.save_atomic(state, ckpt.checkpoint_path(self.run_dir, position["epoch"], self.step))
            resume_ckpt.prune_checkpoints(self.run_dir, self.tc.keep_checkpoints)
            self.last_checkpoint = path
        self._last_ckpt = time.monotonic()
        self._last_ckpt_step = self.step
        return path

    def _log(self, epoch: int) -> dict:
        """One JSONL line: the interval's stats averaged over its finite steps and the ranks. The one
        host sync of the interval; under DDP it also agrees on the host-side conditions."""
        scale_t = self.scaler._get_scale_async() if self.scaler.is_enabled() else None  # noqa: SLF001
        host = self._host_flags() if self.info.distributed else []
        read = self.meter.read(self.info, [*host, self._data_wait], [] if scale_t is None else [scale_t])
        if self.info.distributed:
            self._apply_host_flags(read["host_max"])
        steps = max(self._interval_steps, 1)
        elapsed = max(time.monotonic() - self._interval_start, 1e-9)
        self._interval_start, self._interval_steps, self._data_wait = time.monotonic(), 0, 0.0
        self.nan_total += read["nan"]
        self.overflow_total += read["overflow"]
        stats, lrs = read["stats"], self.schedule.group_lrs()
        record = {"epoch": epoch, "step": self.step}
        record.update({k: stats.get(k, 0.0) for k in STAT_KEYS})
        record.update({k: v for k, v in stats.items() if k not in record})
        record.update({"lr_head": lrs[HEAD_GROUP], "lr_backbone": lrs[BACKBONE_GROUP],
                       "pairs_per_s": steps * self.global_batch / elapsed, "global_batch": self.global_batch,
                       "data_s": read["host_max"][-1] / steps, "step_s": elapsed / steps,
                       "grad_norm": read["grad_norm"], "nan_steps": self.nan_total,
                       "overflow_steps": self.overflow_total})
        if scale_t is not None:
            record["loss_scale"] = read["extra"][0]
        if self.info.is_main:
            self.log.write(record)
        self.last_log = {k: record[k] for k in ("step", "loss", "r_ew")}
        self.first_log = self.first_log or self.last_log
        if read["max_streak"] >= self.tc.max_nan_steps:
            latest = ckpt.latest_checkpoint(self.run_dir)
            raise TrainingError(
                f"stopping: {read['max_streak']} consecutive steps had a NaN/Inf loss or gradient norm (by epoch "
                f"{epoch}, step {self.step}; train.max_nan_steps={self.tc.max_nan_steps}). The weights were not "
                f"updated by those steps; last checkpoint: {latest or 'none'}. Lower the learning rate, check the "
                "data, or set train.amp=off.")
        return record

    @torch.no_grad()
    def validate(self) -> dict:
        """Losses of the objective over the validation pairs (model in eval mode), to ``val_log.jsonl``.

        The pairs are the same every pass (epoch 0 of the validation set) and so are the MVTM masks
        (the objective's generator is reseeded for the pass and restored after it), so passes compare.
        """
        was_training = (self.model.training, self.objective.training)
        generator = getattr(self.objective, "generator", None)
        saved = generator.get_state() if generator is not None else None
        meter, sums, batches = StepMeter(self.device), None, 0
        self.model.eval()
        self.objective.eval()
        try:
            with isolated_rng():
                if generator is not None:
                    generator.manual_seed(rank_seed(self.tc.seed + 1, self.info.rank))
                for batch in epoch_batches(self.val_loader, getattr(self.val_loader, "dataset", None), 0, 0):
                    with self._autocast():
                        _, stats = self.objective(self.model, self._device_batch(batch))
                    vec = meter.stats_vector(stats)
                    sums = vec if sums is None else sums + vec
                    batches += 1
        finally:
            if generator is not None:
                generator.set_state(saved)
            self.model.train(was_training[0])
            self.objective.train(was_training[1])
        if sums is None:
            raise TrainingError("the validation loader gave no batch (data.val_pairs < one batch per process?)")
        total = ddp.all_reduce_(torch.cat([sums, torch.full((1,), float(batches), dtype=sums.dtype,
                                                            device=sums.device)]), self.info).tolist()
        record = {"epoch": self.epoch, "step": self.step, "pairs": int(total[-1]) * self.batch_per_rank}
        record.update({k: total[i] / total[-1] for i, k in enumerate(meter.keys)})
        if self.info.is_main and self.val_log is not None:
            self.val_log.write(record)
        self.last_val = {k: record[k] for k in ("step", "loss", "r_ew") if k in record}
        return record

    # -- the loop ------------------------------------------------------------------------------

    def _install_signal_handlers(self) -> Callable[[], None]:
        def request_stop(signum: int, _frame: Any) -> None:
            if self._stop_signal:  # a second signal: stop now, without the checkpoint
                raise KeyboardInterrupt
            self._stop_signal = True
            if self.info.is_main:
                print(f"\n{signal.Signals(signum).name}: saving a checkpoint after this step, then stopping "
                      "(send it again to stop at once)", file=sys.stderr)

        if threading.current_thread() is not threading.main_thread():
            return lambda: None  # signal handlers can only be set from the main thread
        previous = {s: signal.signal(s, request_stop) for s in (signal.SIGTERM, signal.SIGINT)}
        return lambda: [signal.signal(s, h) for s, h in previous.items()]

    def run(self) -> dict:
        """Train to the end; returns the summary (also written to ``summary.json`` by rank 0)."""
        restore_signals = self._install_signal_handlers()
        self.model.train()
        self.objective.train()
        start_step = self.step
        self._started = started = time.monotonic()
        self._last_ckpt, self._last_ckpt_step = time.monotonic(), self.step
        self._ckpt_due = self._stop_requested = self._time_up = False
        self._interval_start, self._interval_steps, self._data_wait = time.monotonic(), 0, 0.0
        bar = tqdm(total=self.total_steps, initial=self.step, desc=f"train {self.cfg.name}", unit="step",
                   disable=not self.info.is_main, dynamic_ncols=True, mininterval=1.0)
        try:
            with scale.kernel_policy(self.tc.deterministic, self.device):
                while (self.step < self.total_steps and self.epoch < self.tc.epochs and not self._stop_requested
                       and not self._time_up):
                    self._run_epoch(bar)
                if self._last_ckpt_step != self.step:
                    self.save_checkpoint()  # the end of the run (or a stop signal)
        finally:
            bar.close()
            restore_signals()
            release_workers(self.loader)
        return self._finish(start_step, time.monotonic() - started)

    def _next_step_batches(self, batches: Iterator[Any]) -> list[Any]:
        waited = time.perf_counter()
        micro = list(itertools.islice(batches, self.tc.accum_steps))
        self._data_wait += time.perf_counter() - waited
        if len(micro) < self.tc.accum_steps:
            raise TrainingError(
                f"the loader ran out in epoch {self.epoch} after {self.batch_in_epoch} of {self.iters_per_epoch} "
                f"steps (data.pairs_per_epoch / global batch {self.global_batch})")
        return micro

    def _run_epoch(self, bar: tqdm) -> None:
        """From the current data position to the end of the epoch, ``max_steps`` or a stop signal."""
        every = self.tc.ckpt_every_epochs
        batches = epoch_batches(self.loader, self.dataset, self.epoch, self.batch_in_epoch * self.tc.accum_steps)
        while True:
            self._train_step(self._next_step_batches(batches))
            self.step += 1
            self.batch_in_epoch += 1
            self._interval_steps += 1
            if not self.info.distributed:  # one process: its own clocks and signals, no collective needed
                self._apply_host_flags(self._host_flags())
            final = self.step >= self.total_steps or self._stop_requested or self._time_up
            if self.step % self.tc.log_every == 0 or final:
                record = self._log(self.epoch)
                final = self.step >= self.total_steps or self._stop_requested or self._time_up
                bar.set_postfix(loss=f"{record['loss'] or math.nan:.4f}", r_ew=f"{record['r_ew'] or math.nan:.3f}",
                                lr=f"{record['lr_head']:.2e}", refresh=False)
            bar.update(1)
            epoch_end = self.batch_in_epoch >= self.iters_per_epoch
            if epoch_end and self.val_loader is not None and not self._stop_requested:
                self.validate()
            if final:
                return
            if self._ckpt_due or (epoch_end and every > 0 and (self.epoch + 1) % every == 0):
                self.save_checkpoint()
                self._ckpt_due = False
            if epoch_end:
                self.epoch += 1
                self.batch_in_epoch = 0
                return

    def _stop_reason(self) -> str:
        if self.step >= self.total_steps:
            return "max_steps" if self.tc.max_steps is not None and self.step >= self.tc.max_steps else "completed"
        return "signal" if self._stop_requested else "max_minutes" if self._time_up else "completed"

    def _finish(self, start_step: int, seconds: float) -> dict:
        steps = self.step - start_step
        summary = {
            "name": self.cfg.name, "run_dir": str(self.run_dir), "steps": self.step, "steps_this_session": steps,
            "epochs_done": self.step / self.iters_per_epoch, "iters_per_epoch": self.iters_per_epoch,
            "world_size": self.info.world_size, "batch_size": self.tc.batch_size,
            "accum_steps": self.tc.accum_steps, "global_batch": self.global_batch, "lr_factor": self.plan.lr_factor,
            "seconds": seconds, "pairs_per_s": steps * self.global_batch / seconds if seconds > 0 else 0.0,
            "nan_steps": self.nan_total, "overflow_steps": self.overflow_total,
            "interrupted": self._stop_requested and self.step < self.total_steps,
            "stop_reason": self._stop_reason(),
            "first_log": self.first_log, "last_log": self.last_log, "last_val": self.last_val,
            # not latest_checkpoint(): a newer file may be one that --resume skipped as unreadable
            "checkpoint": str(self.last_checkpoint) if self.last_checkpoint else None,
            "resumed_from": str(self.resumed_from) if self.resumed_from else None,
        }
        if self.device.type == "cuda":
            summary["peak_memory_gib"] = torch.cuda.max_memory_allocated(self.device) / 2**30
        summary["rank_fingerprints"] = ddp.all_gather_objects(parameter_fingerprint(self.step_module), self.info)
        if self.info.is_main:
            if not summary["interrupted"]:
                path = ckpt.save_inference_model(self.run_dir / ckpt.FINAL_MODEL, self.model, self.cfg,
                                                 self._data_position()["epoch"], self.step)
                summary["model"] = str(path)
            write_text_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
            self.log.close()
            if self.val_log is not None:
                self.val_log.close()
            print(format_summary(summary), file=sys.stderr)
        return summary


def train(cfg: Config, run_dir: str | Path, *, resume: bool = False, paths_file: str | None = None,
          factory: ComponentsFactory = build_components) -> dict:
    """Train ``cfg`` into ``run_dir`` (joining the torchrun process group if there is one)."""
    info = ddp.setup(cfg.train.device)
    try:
        return Trainer(cfg, run_dir, resume=resume, paths_file=paths_file, factory=factory, info=info).run()
    finally:
        ddp.cleanup()
