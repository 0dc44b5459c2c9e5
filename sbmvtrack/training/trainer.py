"""`sbmvtrack train CONFIG`: the generic trainer. An objective, a model and a data loader go in;
checkpoints, ``train_log.jsonl``, ``config.yaml``, ``summary.json`` and ``model_final.pt`` come out.

Scale. ``train.batch_size`` is the *global* batch and ``data.pairs_per_epoch`` the pairs per epoch
over all processes: under ``torchrun`` with W processes (NCCL on GPU, gloo on CPU, one or more nodes)
each one loads ``batch_size / W`` pairs per step, and an epoch is ``pairs_per_epoch / batch_size``
optimizer steps whatever W is. LR rule: no scaling. The global batch, and so the gradient (DDP
averages it over ranks), is the same as in a single process, so the paper's rates apply unchanged.
BatchNorm statistics are per process (no SyncBN, as in the OSTrack family), i.e. over
``batch_size / W`` samples; rank 0's running statistics are the ones broadcast and saved.

Precision. ``train.amp``: 'off' (fp32), 'bf16' (autocast; CPU or CUDA) or 'fp16' (CUDA autocast with a
GradScaler). Gradients are clipped to ``train.grad_clip`` (total norm, after unscaling).

Faults. Checkpoints are written atomically every ``ckpt_every_epochs`` epochs and/or
``ckpt_every_minutes`` minutes and at the end; ``--resume`` continues from the newest one. A step
whose loss or gradient norm is NaN/Inf (on any rank) is skipped on every rank and counted;
``max_nan_steps`` in a row stop the run. SIGTERM/SIGINT save a checkpoint at the end of the current
step and stop (a second signal stops at once). ``max_steps`` / ``max_minutes`` end a run early with a
final checkpoint and ``model_final.pt``; ``--resume`` with a larger limit continues it.

Determinism. Every draw of a step comes from state the checkpoint holds: the global python / numpy /
torch RNGs (seeded per rank) and the ``_extra_state`` of the model and objective (the objective's
mask / layout generator, reseeded per rank through ``set_seed``), both kept per rank. Data items are a
function of (seed, epoch, index) and are fetched with the global RNGs isolated, and a resumed epoch
skips its done batches by index. So on CPU, with the same thread count, a resumed run is bit for bit
the run that was never stopped.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import random
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from sbmvtrack.config import Config, ConfigError, load_config, save_config, to_dict, write_text_atomic
from sbmvtrack.training import checkpoint as ckpt
from sbmvtrack.training import distributed as ddp
from sbmvtrack.training.logger import STAT_KEYS, StatAverager, TrainLog
from sbmvtrack.training.optim import build_optimizer
from sbmvtrack.training.schedule import BACKBONE_GROUP, HEAD_GROUP, WarmupStepSchedule

# Config keys that may differ between a checkpoint and the run resuming it without a warning.
_RESUME_FREE_KEYS = ("name", "train.max_steps", "train.max_minutes", "train.epochs", "train.device", "train.log_every",
                     "train.ckpt_every_epochs", "train.ckpt_every_minutes", "train.keep_checkpoints",
                     "train.tensorboard", "train.max_nan_steps", "data.num_workers")


class TrainingError(RuntimeError):
    """The run cannot go on (repeated non-finite steps, a broken data contract, a bad run directory)."""


@dataclass
class Components:
    """What the trainer trains: the network, the objective (with its own training-only parameters),
    the map-style dataset (``set_epoch``) and the loader built on it (``per-rank batch`` pairs)."""

    model: nn.Module
    objective: nn.Module
    dataset: Any
    loader: torch.utils.data.DataLoader


ComponentsFactory = Callable[[Config, "str | None", ddp.DistInfo, int], Components]


def build_components(cfg: Config, paths_file: str | None, info: ddp.DistInfo, batch_per_rank: int) -> Components:
    """The real network, objective and data pipeline of the config."""
    from sbmvtrack.data import build_train_dataset, build_train_loader
    from sbmvtrack.losses.objective import build_objective
    from sbmvtrack.models import build_model, firing_init

    model = build_model(cfg.model)
    dataset = build_train_dataset(cfg.data, cfg.model.template_size, cfg.model.search_size, cfg.train.seed,
                                  paths_file)
    if firing_init.applies(cfg.model):  # the same pairs on every rank, so ranks stay identical
        firing_init.init_firing_band(model, calibration_views(dataset, FIRING_INIT_PAIRS))
        model.train()
    objective = build_objective(cfg.loss, model)
    loader = build_train_loader(dataset, batch_per_rank, cfg.data.num_workers, cfg.train.seed, info.rank,
                                info.world_size)
    return Components(model, objective, dataset, loader)


FIRING_INIT_PAIRS = 16  # training pairs the firing-band initialisation calibrates on


def calibration_views(dataset: Any, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(z1, z2, x) of the first ``n`` training pairs of epoch 0 (a deterministic batch)."""
    items = [dataset[i] for i in range(min(n, len(dataset)))]
    return tuple(torch.stack([it[k] for it in items]) for k in ("z1", "z2", "x"))


# ----------------------------------------------------------------------------------------------
# Small helpers
# ----------------------------------------------------------------------------------------------


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rank_seed(seed: int, rank: int) -> int:
    """A per-rank seed for the training-time randomness (RPM layouts, masks), decorrelated from init."""
    return int(np.random.SeedSequence([seed, rank, 0x5B]).generate_state(1)[0])


@contextlib.contextmanager
def isolated_rng() -> Iterator[None]:
    """Run data fetching without touching the global RNG streams the model and objective use."""
    py, npy, th = random.getstate(), np.random.get_state(), torch.get_rng_state()
    try:
        yield
    finally:
        random.setstate(py)
        np.random.set_state(npy)
        torch.set_rng_state(th)


class _SkipBatches:
    """A batch sampler that drops the first ``skip`` batches of another (cheap: indices only)."""

    def __init__(self, batch_sampler: Any, skip: int) -> None:
        self.batch_sampler, self.skip = batch_sampler, skip

    def __iter__(self) -> Iterator[list[int]]:
        for i, batch in enumerate(self.batch_sampler):
            if i >= self.skip:
                yield batch

    def __len__(self) -> int:
        return max(0, len(self.batch_sampler) - self.skip)


def epoch_batches(loader: torch.utils.data.DataLoader, dataset: Any, epoch: int, skip: int) -> Iterator[Any]:
    """The batches of ``epoch`` from batch ``skip`` on; a resumed epoch does not reload skipped items."""
    for obj in (dataset, loader.sampler, getattr(loader.batch_sampler, "sampler", None)):
        if obj is not None and hasattr(obj, "set_epoch"):
            obj.set_epoch(epoch)
    if skip and loader.batch_sampler is not None:
        kwargs = {"prefetch_factor": loader.prefetch_factor} if loader.num_workers > 0 else {}
        loader = torch.utils.data.DataLoader(
            loader.dataset, batch_sampler=_SkipBatches(loader.batch_sampler, skip), num_workers=loader.num_workers,
            collate_fn=loader.collate_fn, pin_memory=loader.pin_memory, timeout=loader.timeout,
            worker_init_fn=loader.worker_init_fn, multiprocessing_context=loader.multiprocessing_context,
            generator=loader.generator, **kwargs)
        skip = 0
    with isolated_rng():
        it = iter(loader)
    for i in range(sys.maxsize):
        with isolated_rng():
            try:
                batch = next(it)
            except StopIteration:
                return
        if i >= skip:
            yield batch


def to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(to_device(v, device) for v in batch)
    return batch


def _diff_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    keys = []
    for k in sorted(set(a) | set(b)):
        full = f"{prefix}{k}"
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            keys.extend(_diff_keys(va, vb, f"{full}."))
        elif va != vb:
            keys.append(full)
    return keys


def _fmt_duration(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def parameter_fingerprint(module: nn.Module) -> str:
    """SHA-256 over every parameter: equal on every rank when DDP keeps the weights in sync.

    Buffers are left out: BatchNorm running statistics are updated from each rank's own batch and
    re-broadcast from rank 0 at the next forward, so they legitimately differ after the last step.
    """
    import hashlib

    h = hashlib.sha256()
    for name, tensor in sorted(module.named_parameters()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


class _ObjectiveStep(nn.Module):
    """Model + objective as one module, so DDP synchronises the objective's parameters too."""

    def __init__(self, model: nn.Module, objective: nn.Module) -> None:
        super().__init__()
        self.model = model
        self.objective = objective

    def forward(self, batch: dict) -> tuple[torch.Tensor, dict]:
        return self.objective(self.model, batch)


# ----------------------------------------------------------------------------------------------
# The trainer
# ----------------------------------------------------------------------------------------------


@dataclass
class StepOutcome:
    ok: bool
    loss: float
    grad_norm: float
    stats: dict[str, float]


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
        self.batch_per_rank = self.tc.batch_size // self.info.world_size
        self.iters_per_epoch = cfg.data.pairs_per_epoch // self.tc.batch_size
        total = self.iters_per_epoch * self.tc.epochs
        self.total_steps = min(total, self.tc.max_steps) if self.tc.max_steps is not None else total

        # Same init on every rank (DDP also broadcasts rank 0's weights), then per-rank training randomness.
        seed_everything(self.tc.seed)
        comps = factory(cfg, paths_file, self.info, self.batch_per_rank)
        self.model = comps.model.to(self.device)
        self.objective = comps.objective.to(self.device)
        self.dataset, self.loader = comps.dataset, comps.loader
        if self.loader.generator is None:  # worker base seeds from a private stream, not the global one
            self.loader.generator = torch.Generator().manual_seed(self.tc.seed)
        seed_everything(rank_seed(self.tc.seed, self.info.rank))
        if hasattr(self.objective, "set_seed"):  # its own mask / layout generator, different on every rank
            self.objective.set_seed(rank_seed(self.tc.seed, self.info.rank))

        self.optimizer = build_optimizer(self.model, self.objective, self.tc)
        self.schedule = WarmupStepSchedule(self.optimizer, self.iters_per_epoch, self.tc.warmup_epochs,
                                           self.tc.lr_drop_epoch, self.tc.lr_gamma)
        self.amp_dtype = {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}[self.tc.amp]
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=self.tc.amp == "fp16")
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
        self.nan_streak = 0
        self.averager = StatAverager()
        self.first_log: dict | None = None
        self.last_log: dict | None = None
        self._stop_signal = False
        self.resumed_from: Path | None = None
        self.last_checkpoint: Path | None = None  # the newest one this run wrote or resumed from
        self._prepare_run_dir(resume)

    # -- setup ---------------------------------------------------------------------------------

    def _check_settings(self) -> None:
        tc, world = self.tc, self.info.world_size
        if tc.batch_size % world:
            raise ConfigError(f"train.batch_size={tc.batch_size} must be divisible by the {world} processes")
        if self.cfg.data.pairs_per_epoch < tc.batch_size:
            raise ConfigError(f"data.pairs_per_epoch={self.cfg.data.pairs_per_epoch} is smaller than "
                              f"train.batch_size={tc.batch_size}")
        if tc.amp not in ("off", "bf16", "fp16"):
            raise ConfigError(f"train.amp must be 'off', 'bf16' or 'fp16', got '{tc.amp}'")
        if tc.amp == "fp16" and self.device.type != "cuda":
            raise ConfigError("train.amp='fp16' needs CUDA; use 'bf16' or 'off' on CPU")
        if tc.max_steps is not None and tc.max_steps <= 0:
            raise ConfigError(f"train.max_steps must be positive or null, got {tc.max_steps}")
        if tc.max_nan_steps <= 0:
            raise ConfigError(f"train.max_nan_steps must be positive, got {tc.max_nan_steps}")

    def _prepare_run_dir(self, resume: bool) -> None:
        found = ckpt.latest_checkpoint(self.run_dir)
        if found is not None and not resume:
            raise TrainingError(f"{self.run_dir} already holds checkpoints (newest: {found.name}); pass --resume "
                                "to continue that run, or choose another --output")
        loaded = ckpt.load_latest(self.run_dir) if resume else None
        if loaded is not None:
            self._restore(*loaded)
        elif resume and self.info.is_main:
            print(f"--resume: no checkpoint in {self.run_dir}; starting from scratch", file=sys.stderr)
        ddp.barrier(self.info)  # every rank has read the checkpoint before rank 0 may prune it
        if self.info.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            ckpt.remove_stale_temp_files(self.run_dir)
            save_config(self.cfg, self.run_dir / "config.yaml")
            self.log = TrainLog(self.run_dir, self.step if loaded else None, self.tc.tensorboard)

    def _restore(self, path: Path, state: dict) -> None:
        changed = [k for k in _diff_keys(to_dict(self.cfg), state.get("config", {}))
                   if not k.startswith(_RESUME_FREE_KEYS)]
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
        self.first_log, self.last_log = state.get("first_log"), state.get("last_log")
        ranks = state["ranks"]
        if len(ranks) == self.info.world_size:
            mine = ranks[self.info.rank]
            ckpt.restore_rng_state(mine["rng"])
            for name, module in (("model", self.model), ("objective", self.objective)):
                if mine["local_state"][name]:
                    module.load_state_dict(mine["local_state"][name], strict=False)
            self.averager.load_state_dict(mine["averager"])
        else:  # a different world size cannot replay the same per-rank streams
            if self.info.is_main:
                print(f"warning: {path.name} was written by {len(ranks)} processes, this run has "
                      f"{self.info.world_size}: training continues, but not bit-exactly", file=sys.stderr)
            seed_everything(rank_seed(self.tc.seed + self.step, self.info.rank))
            if hasattr(self.objective, "set_seed"):
                self.objective.set_seed(rank_seed(self.tc.seed + self.step, self.info.rank))
        self.resumed_from = self.last_checkpoint = path

    # -- one step ------------------------------------------------------------------------------

    def _forward_backward(self, batch: dict) -> tuple[torch.Tensor, dict]:
        autocast = torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.amp_dtype is not None)
        with autocast:
            loss, stats = self.step_module(batch)
        self.scaler.scale(loss.float()).backward()
        return loss.detach(), stats

    def _train_step(self, batch: dict) -> StepOutcome:
        self.schedule.apply(self.step)
        loss, stats = self._forward_backward(to_device(batch, self.device))
        self.scaler.unscale_(self.optimizer)
        clip = self.tc.grad_clip if self.tc.grad_clip > 0 else math.inf
        grad_norm = float(torch.nn.utils.clip_grad_norm_(self.params, clip))
        loss_value = float(loss)
        due = self.tc.ckpt_every_minutes > 0 and time.monotonic() - self._last_ckpt >= 60 * self.tc.ckpt_every_minutes
        time_up = self.tc.max_minutes is not None and time.monotonic() - self._started >= 60 * self.tc.max_minutes
        # One collective per step: rank 0's clocks decide for everyone, any rank's NaN or signal counts.
        flags = torch.tensor([not math.isfinite(loss_value), due and self.info.is_main, self._stop_signal,
                              time_up and self.info.is_main], dtype=torch.float32, device=self.device)
        flags = ddp.all_reduce_(flags, self.info, op="max").tolist()
        self._ckpt_due, self._stop_requested, self._time_up = bool(flags[1]), bool(flags[2]), bool(flags[3])
        ok = not flags[0] and math.isfinite(grad_norm)
        if ok:
            self.scaler.step(self.optimizer)
        self.scaler.update()
        self.optimizer.zero_grad(set_to_none=True)
        return StepOutcome(ok, loss_value, grad_norm, {k: float(v) for k, v in stats.items()})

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
        """Collective: every rank contributes its RNG state; rank 0 writes."""
        ranks = ddp.all_gather_objects({"rng": ckpt.capture_rng_state(), "averager": self.averager.state_dict(),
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
                "nan_steps_total": self.nan_total, "first_log": self.first_log, "last_log": self.last_log,
                "world_size": self.info.world_size, "config": to_dict(self.cfg),
            }
            path = ckpt.save_atomic(state, ckpt.checkpoint_path(self.run_dir, position["epoch"], self.step))
            ckpt.prune_checkpoints(self.run_dir, self.tc.keep_checkpoints)
            self.last_checkpoint = path
        self._last_ckpt = time.monotonic()
        self._last_ckpt_step = self.step
        return path

    def _log(self, epoch: int, grad_norm: float) -> dict:
        """One JSONL line: the objective's stats averaged since the last line and over the ranks."""
        stats = self.averager.reduce(self.info, self.device)
        self.averager.reset()
        elapsed = max(time.monotonic() - self._interval_start, 1e-9)
        interval_steps, self._interval_start, self._interval_steps = self._interval_steps, time.monotonic(), 0
        lrs = self.schedule.group_lrs()
        record = {"epoch": epoch, "step": self.step}
        record.update({k: stats.get(k, 0.0) for k in STAT_KEYS})
        record.update({k: v for k, v in stats.items() if k not in record})
        record.update({"lr_head": lrs[HEAD_GROUP], "lr_backbone": lrs[BACKBONE_GROUP],
                       "pairs_per_s": interval_steps * self.tc.batch_size / elapsed,
                       "grad_norm": grad_norm, "nan_steps": self.nan_total})
        if self.info.is_main:
            self.log.write(record)
        self.last_log = {k: record[k] for k in ("step", "loss", "r_ew")}
        self.first_log = self.first_log or self.last_log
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
        self._interval_start, self._interval_steps = time.monotonic(), 0
        bar = tqdm(total=self.total_steps, initial=self.step, desc=f"train {self.cfg.name}", unit="step",
                   disable=not self.info.is_main, dynamic_ncols=True, mininterval=1.0)
        try:
            while (self.step < self.total_steps and self.epoch < self.tc.epochs and not self._stop_requested
                   and not self._time_up):
                self._run_epoch(bar)
            if self._last_ckpt_step != self.step:
                self.save_checkpoint()  # the end of the run (or a stop signal)
        finally:
            bar.close()
            restore_signals()
        return self._finish(start_step, time.monotonic() - started)

    def _run_epoch(self, bar: tqdm) -> None:
        """From the current data position to the end of the epoch, ``max_steps`` or a stop signal."""
        every = self.tc.ckpt_every_epochs
        for batch in epoch_batches(self.loader, self.dataset, self.epoch, self.batch_in_epoch):
            out = self._train_step(batch)
            self.step += 1
            self.batch_in_epoch += 1
            self._interval_steps += 1
            self._account(out)
            final = self.step >= self.total_steps or self._stop_requested or self._time_up
            if self.step % self.tc.log_every == 0 or final:
                record = self._log(self.epoch, out.grad_norm)
                bar.set_postfix(loss=f"{record['loss']:.4f}", r_ew=f"{record['r_ew']:.3f}",
                                lr=f"{record['lr_head']:.2e}", refresh=False)
            bar.update(1)
            epoch_end = self.batch_in_epoch >= self.iters_per_epoch
            if final:
                return
            if self._ckpt_due or (epoch_end and every > 0 and (self.epoch + 1) % every == 0):
                self.save_checkpoint()
            if epoch_end:
                self.epoch += 1
                self.batch_in_epoch = 0
                return
        raise TrainingError(f"the loader gave {self.batch_in_epoch} batches in epoch {self.epoch}, expected "
                            f"{self.iters_per_epoch} (data.pairs_per_epoch / train.batch_size)")

    def _stop_reason(self) -> str:
        if self.step >= self.total_steps:
            return "max_steps" if self.tc.max_steps is not None and self.step >= self.tc.max_steps else "completed"
        return "signal" if self._stop_requested else "max_minutes" if self._time_up else "completed"

    def _account(self, out: StepOutcome) -> None:
        if out.ok:
            self.nan_streak = 0
            self.averager.add(out.stats)
            return
        self.nan_total += 1
        self.nan_streak += 1
        if self.nan_streak >= self.tc.max_nan_steps:
            latest = ckpt.latest_checkpoint(self.run_dir)
            raise TrainingError(
                f"stopping: {self.nan_streak} consecutive steps had a NaN/Inf loss or gradient norm (the last at "
                f"epoch {self.epoch}, step {self.step}; train.max_nan_steps={self.tc.max_nan_steps}). The weights "
                f"were not updated by those steps; last checkpoint: {latest or 'none'}. Lower the learning rate, "
                "check the data, or set train.amp=off.")

    def _finish(self, start_step: int, seconds: float) -> dict:
        steps = self.step - start_step
        summary = {
            "name": self.cfg.name, "run_dir": str(self.run_dir), "steps": self.step, "steps_this_session": steps,
            "epochs_done": self.step / self.iters_per_epoch, "iters_per_epoch": self.iters_per_epoch,
            "world_size": self.info.world_size, "batch_size": self.tc.batch_size, "seconds": seconds,
            "pairs_per_s": steps * self.tc.batch_size / seconds if seconds > 0 else 0.0,
            "nan_steps": self.nan_total, "interrupted": self._stop_requested and self.step < self.total_steps,
            "stop_reason": self._stop_reason(),
            "first_log": self.first_log, "last_log": self.last_log,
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
            import json

            write_text_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")
            self.log.close()
            print(format_summary(summary), file=sys.stderr)
        return summary


def format_summary(s: dict) -> str:
    state = "stopped (signal)" if s["interrupted"] else f"finished ({s['stop_reason']})"
    lines = [f"training {state}: {s['name']}, step {s['steps']} ({s['epochs_done']:.2f} epochs), "
             f"{s['steps_this_session']} steps in {_fmt_duration(s['seconds'])}, {s['pairs_per_s']:.1f} pairs/s, "
             f"{s['world_size']} process(es)"]
    first, last = s["first_log"], s["last_log"]
    if first and last:
        lines.append(f"  loss {first['loss']:.4f} (step {first['step']}) -> {last['loss']:.4f} (step {last['step']});"
                     f" r_ew {first['r_ew']:.4f} -> {last['r_ew']:.4f}")
    lines.append(f"  skipped NaN/Inf steps: {s['nan_steps']}")
    if "peak_memory_gib" in s:
        lines.append(f"  peak GPU memory: {s['peak_memory_gib']:.2f} GiB")
    lines.append(f"  checkpoint: {s['checkpoint']}")
    if s.get("model"):
        lines.append(f"  inference weights: {s['model']}")
    if s["interrupted"]:
        lines.append(f"  continue with: sbmvtrack train CONFIG --output {s['run_dir']} --resume")
    return "\n".join(lines)


def train(cfg: Config, run_dir: str | Path, *, resume: bool = False, paths_file: str | None = None,
          factory: ComponentsFactory = build_components) -> dict:
    """Train ``cfg`` into ``run_dir`` (joining the torchrun process group if there is one)."""
    info = ddp.setup(cfg.train.device)
    try:
        return Trainer(cfg, run_dir, resume=resume, paths_file=paths_file, factory=factory, info=info).run()
    finally:
        ddp.cleanup()


def cmd_train(args: argparse.Namespace) -> int:
    """``sbmvtrack train CONFIG [--output DIR] [--resume] [--set k=v ...] [--paths FILE]``.

    The config, the device and the run folder are checked before anything is built; other errors
    (a bad dataset root, a broken checkpoint, a full disk) reach the command line's error boundary.
    """
    from sbmvtrack.preflight import check_device, check_output_dir

    try:
        cfg = load_config(args.config, args.set)
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    run_dir = Path(args.output) if args.output else Path("runs") / cfg.name
    check_device(cfg.train.device, "train.device")
    check_output_dir(run_dir, "--output" if args.output else "run folder")
    try:
        train(cfg, run_dir, resume=args.resume, paths_file=args.paths)
    except KeyboardInterrupt:
        print(f"interrupted; the newest checkpoint in {run_dir / ckpt.CHECKPOINT_DIR} is whole", file=sys.stderr)
        return 130
    return 0
