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
prepare.py (device checks, SyncBN, channels-last, compile, the DDP-wrapped step module, autocast),
distributed.py (process group, DDP, collectives, the host flags the ranks agree on), resume.py
(checkpoints: their contents, save, restore, pruning, RNG states), progress.py (the bar, the log
line, the summary), logger.py (the log files, the device-side step statistics), validation.py (a
validation pass), components.py (model, objective and data from the config), seeding.py (seeds, RNG
isolation), batches.py (an epoch's batches from a resume position), run_state.py (run-folder refusal,
resume config differences, rank fingerprints); the command is commands/train.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import json
import math
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.errors import TrainingError
from sbmvtrack.foundation.fileio import write_text_atomic
from sbmvtrack.training import distributed as ddp
from sbmvtrack.training import prepare, progress, scale
from sbmvtrack.training.batches import epoch_batches, release_workers
from sbmvtrack.training.components import ComponentsFactory, build_components
from sbmvtrack.training.logger import StepMeter, open_logs
from sbmvtrack.training.optim import build_optimizer, step_unless
from sbmvtrack.training.resume import Checkpointer, RunProgress, TrainingParts
from sbmvtrack.training.run_state import parameter_fingerprint
from sbmvtrack.training.schedule import WarmupStepSchedule
from sbmvtrack.training.seeding import rank_seed, seed_everything, shared_seed
from sbmvtrack.training.validation import validation_losses


class StopSignals:
    """SIGTERM / SIGINT during a run: the first asks for a checkpoint at the end of the current step
    and a stop; a second stops at once (KeyboardInterrupt, no checkpoint)."""

    def __init__(self, announce: bool) -> None:
        self.received = False
        self._announce = announce  # rank 0 says what happens; the other ranks stay quiet

    def _handle(self, signum: int, _frame: Any) -> None:
        if self.received:
            raise KeyboardInterrupt
        self.received = True
        if self._announce:
            print(f"\n{signal.Signals(signum).name}: saving a checkpoint after this step, then stopping "
                  "(send it again to stop at once)", file=sys.stderr)

    @contextlib.contextmanager
    def handled(self) -> Iterator[None]:
        """The handlers installed for the block (only the main thread may set them)."""
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {s: signal.signal(s, self._handle) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


class Trainer:
    """One training run in ``run_dir``; :meth:`run` trains to the end (or ``max_steps``).

    ``info`` is the process group the caller set up and tears down (:func:`train` holds it in
    ``ddp.process_group``), so a Trainer never joins a group that nothing would leave."""

    def __init__(self, cfg: Config, run_dir: str | Path, *, info: ddp.DistInfo, resume: bool = False,
                 paths_file: str | None = None, factory: ComponentsFactory = build_components) -> None:
        self.cfg, self.tc, self.run_dir = cfg, cfg.train, Path(run_dir)
        self.info = info
        self.device = self.info.device
        prepare.check_settings(cfg, self.info)
        self.plan = scale.plan_batches(self.tc, cfg.data.pairs_per_epoch, self.info.world_size)
        total = self.iters_per_epoch * self.tc.epochs
        self.total_steps = min(total, self.tc.max_steps) if self.tc.max_steps is not None else total
        # the order of these two fixes which draws the seeded RNGs give: keep it (same seed, same run)
        self._build_components(factory, paths_file)
        self._build_optimization()
        self.progress = RunProgress()
        self.meter = StepMeter(self.device)
        self.checkpoints = Checkpointer(self.run_dir, cfg, self.info, self.plan)
        self.signals = StopSignals(announce=self.info.is_main)
        self.flags = ddp.HostFlags()
        self.interval = progress.Interval()
        self._prepare_run_dir(resume)
        if self.info.is_main:
            print(f"training {cfg.name}: {self.plan.describe(self.tc)}", file=sys.stderr)

    # -- setup ---------------------------------------------------------------------------------

    @property
    def global_batch(self) -> int:
        return self.plan.global_batch

    @property
    def iters_per_epoch(self) -> int:
        return self.plan.iters_per_epoch

    @property
    def step(self) -> int:
        return self.progress.step

    def _build_components(self, factory: ComponentsFactory, paths_file: str | None) -> None:
        """Model, objective and data: the same init on every rank (DDP also broadcasts rank 0's
        weights), then the per-rank training randomness."""
        seed, rank = self.tc.seed, self.info.rank
        seed_everything(seed)
        comps = factory(self.cfg, paths_file, self.info, self.tc.batch_size)
        self.model = prepare.prepare_model(comps.model, self.tc, self.info)
        self.objective = comps.objective.to(self.device)
        self.dataset, self.loader, self.val_loader = comps.dataset, comps.loader, comps.val_loader
        if self.loader.generator is None:  # worker base seeds from a private stream, not the global one
            self.loader.generator = torch.Generator().manual_seed(seed)
        seed_everything(rank_seed(seed, rank))
        if hasattr(self.objective, "set_seed"):  # its own mask / layout generator, different on every rank
            self.objective.set_seed(rank_seed(seed, rank))
        if prepare.synced_bn(self.tc, self.info) and hasattr(self.objective, "share_orientations"):
            self.objective.share_orientations(shared_seed(seed))  # same sub-batches on every rank

    def _build_optimization(self) -> None:
        """Optimizer, schedule, precision and the (compiled, DDP-wrapped) module a step runs."""
        tc = self.tc
        self.optimizer = build_optimizer(self.model, self.objective, tc, self.plan.lr_factor)
        self.schedule = WarmupStepSchedule(self.optimizer, self.iters_per_epoch, tc.warmup_epochs,
                                           tc.lr_drop_epoch, tc.lr_gamma)
        self.placement = prepare.BatchPlacement.of(tc, self.device)
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=tc.amp == "fp16")
        self.step_module = prepare.build_step_module(self.model, self.objective, tc, self.info)
        self.params = [p for g in self.optimizer.param_groups for p in g["params"]]

    def _parts(self) -> TrainingParts:
        """What a checkpoint holds, as the trainer has it now."""
        return TrainingParts(self.model, self.objective, self.optimizer, self.schedule, self.scaler, self.meter)

    def _prepare_run_dir(self, resume: bool) -> None:
        loaded = self.checkpoints.find(resume)
        if loaded is not None:
            self.progress = self.checkpoints.restore(*loaded, self._parts())
        ddp.barrier(self.info)  # every rank has read the checkpoint before rank 0 may prune it
        if self.info.is_main:
            self.checkpoints.prepare_folder()
            self.log, self.val_log = open_logs(self.run_dir, self.step if loaded else None, self.tc.tensorboard,
                                               self.val_loader is not None)

    # -- one step ------------------------------------------------------------------------------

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
                with self.placement.autocast():
                    loss, stats = self.step_module(self.placement.batch(batch))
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

    def _next_step_batches(self, batches: Iterator[Any]) -> list[Any]:
        waited = time.perf_counter()
        micro = list(itertools.islice(batches, self.tc.accum_steps))
        self.interval.data_wait += time.perf_counter() - waited
        if len(micro) < self.tc.accum_steps:
            raise TrainingError(
                f"the loader ran out in epoch {self.progress.epoch} after {self.progress.batch_in_epoch} of "
                f"{self.iters_per_epoch} steps (data.pairs_per_epoch / global batch {self.global_batch})")
        return micro

    # -- stop conditions -----------------------------------------------------------------------

    def _local_flags(self) -> ddp.HostFlags:
        """This rank's clocks and signals (under DDP only rank 0's clocks count, see HostFlags)."""
        now = time.monotonic()
        due = self.tc.ckpt_every_minutes > 0 and now - self._last_ckpt >= 60 * self.tc.ckpt_every_minutes
        time_up = self.tc.max_minutes is not None and now - self._started >= 60 * self.tc.max_minutes
        return ddp.HostFlags(due, self.signals.received, time_up)

    def _stopping(self) -> bool:
        return self.step >= self.total_steps or self.flags.stop or self.flags.time_up

    def _stop_reason(self) -> str:
        if self.step >= self.total_steps:
            return "max_steps" if self.tc.max_steps is not None and self.step >= self.tc.max_steps else "completed"
        return "signal" if self.flags.stop else "max_minutes" if self.flags.time_up else "completed"

    def _check_nan_streak(self, streak: int, epoch: int) -> None:
        if streak >= self.tc.max_nan_steps:
            latest = self.checkpoints.newest_on_disk()
            raise TrainingError(
                f"stopping: {streak} consecutive steps had a NaN/Inf loss or gradient norm (by epoch "
                f"{epoch}, step {self.step}; train.max_nan_steps={self.tc.max_nan_steps}). The weights were not "
                f"updated by those steps; last checkpoint: {latest or 'none'}. Lower the learning rate, check the "
                "data, or set train.amp=off.")

    # -- checkpoints, logs and validation ------------------------------------------------------

    def save_checkpoint(self) -> Path | None:
        """Collective: every rank contributes its RNG and meter state; rank 0 writes."""
        path = self.checkpoints.save(self._parts(), self.progress)
        self._last_ckpt, self._last_ckpt_step = time.monotonic(), self.step
        return path

    def _log(self, epoch: int) -> dict:
        """One JSONL line: the interval's stats averaged over its finite steps and the ranks. The one
        host sync of the interval; under DDP it also agrees on the host-side conditions."""
        scale_t = self.scaler._get_scale_async() if self.scaler.is_enabled() else None  # noqa: SLF001
        host = self._local_flags().vector(self.info) if self.info.distributed else []
        read = self.meter.read(self.info, [*host, self.interval.data_wait], [] if scale_t is None else [scale_t])
        if self.info.distributed:
            self.flags = ddp.HostFlags.from_vector(read["host_max"])
        steps, elapsed = self.interval.close()
        run = self.progress
        run.nan_total += read["nan"]
        run.overflow_total += read["overflow"]
        record = progress.log_record(epoch, run, read, self.schedule.group_lrs(), steps, elapsed, self.global_batch)
        if self.info.is_main:
            self.log.write(record)
        run.last_log = {k: record[k] for k in ("step", "loss", "r_ew")}
        run.first_log = run.first_log or run.last_log
        self._check_nan_streak(read["max_streak"], epoch)
        return record

    def validate(self) -> dict:
        """Losses of the objective over the validation pairs (model in eval mode), to ``val_log.jsonl``."""
        means, batches = validation_losses(self.model, self.objective, self.val_loader, self.placement,
                                           self.tc.seed, self.info)
        record = {"epoch": self.progress.epoch, "step": self.step, "pairs": batches * self.tc.batch_size, **means}
        if self.info.is_main and self.val_log is not None:
            self.val_log.write(record)
        self.progress.last_val = {k: record[k] for k in ("step", "loss", "r_ew") if k in record}
        return record

    # -- the loop ------------------------------------------------------------------------------

    def run(self) -> dict:
        """Train to the end; returns the summary (also written to ``summary.json`` by rank 0)."""
        self.model.train()
        self.objective.train()
        start_step, started = self.step, time.monotonic()
        self._started, self._last_ckpt, self._last_ckpt_step = started, time.monotonic(), self.step
        self.flags, self.interval = ddp.HostFlags(), progress.Interval()
        bar = progress.progress_bar(self.total_steps, self.step, self.cfg.name, self.info.is_main)
        try:
            with self.signals.handled(), scale.kernel_policy(self.tc.deterministic, self.device):
                while self.progress.epoch < self.tc.epochs and not self._stopping():
                    self._run_epoch(bar)
                if self._last_ckpt_step != self.step:
                    self.save_checkpoint()  # the end of the run (or a stop signal)
        finally:
            bar.close()
            release_workers(self.loader)
        return self._finish(start_step, time.monotonic() - started)

    def _run_epoch(self, bar: tqdm) -> None:
        """From the current data position to the end of the epoch, ``max_steps`` or a stop signal."""
        run, every = self.progress, self.tc.ckpt_every_epochs
        batches = epoch_batches(self.loader, self.dataset, run.epoch, run.batch_in_epoch * self.tc.accum_steps)
        while True:
            self._train_step(self._next_step_batches(batches))
            run.step += 1
            run.batch_in_epoch += 1
            self.interval.steps += 1
            if not self.info.distributed:  # one process: its own clocks and signals, no collective needed
                self.flags = self._local_flags()
            final = self._stopping()
            if self.step % self.tc.log_every == 0 or final:
                record = self._log(run.epoch)
                final = self._stopping()  # under DDP the flags were agreed on just now
                progress.show_record(bar, record)
            bar.update(1)
            epoch_end = run.batch_in_epoch >= self.iters_per_epoch
            if epoch_end and self.val_loader is not None and not self.flags.stop:
                self.validate()
            if final:
                return
            if self.flags.ckpt_due or (epoch_end and every > 0 and (run.epoch + 1) % every == 0):
                self.save_checkpoint()
                self.flags = dataclasses.replace(self.flags, ckpt_due=False)
            if epoch_end:
                run.epoch += 1
                run.batch_in_epoch = 0
                return

    def _finish(self, start_step: int, seconds: float) -> dict:
        interrupted = self.flags.stop and self.step < self.total_steps
        summary = progress.run_summary(
            self.cfg.name, self.run_dir, self.plan, self.progress, steps=self.step - start_step, seconds=seconds,
            interrupted=interrupted, stop_reason=self._stop_reason(), checkpoint=self.checkpoints.last,
            resumed_from=self.checkpoints.resumed_from)
        if self.device.type == "cuda":
            summary["peak_memory_gib"] = torch.cuda.max_memory_allocated(self.device) / 2**30
        summary["rank_fingerprints"] = ddp.all_gather_objects(parameter_fingerprint(self.step_module), self.info)
        if self.info.is_main:
            self._write_outputs(summary)
        return summary

    def _write_outputs(self, summary: dict) -> None:
        """Rank 0 at the end: ``model_final.pt`` (unless stopped by a signal), ``summary.json``, the logs closed."""
        if not summary["interrupted"]:
            summary["model"] = str(self.checkpoints.save_final_model(self.model, self.progress))
        write_text_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
        self.log.close()
        if self.val_log is not None:
            self.val_log.close()
        print(progress.format_summary(summary), file=sys.stderr)


def train(cfg: Config, run_dir: str | Path, *, resume: bool = False, paths_file: str | None = None,
          factory: ComponentsFactory = build_components) -> dict:
    """Train ``cfg`` into ``run_dir`` (joining the torchrun process group if there is one)."""
    with ddp.process_group(cfg.train.device) as info:
        return Trainer(cfg, run_dir, resume=resume, paths_file=paths_file, factory=factory, info=info).run()
