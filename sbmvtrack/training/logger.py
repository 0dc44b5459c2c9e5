"""Training logs: ``train_log.jsonl`` (one JSON object per logged step), ``val_log.jsonl`` (one per
validation pass), optional TensorBoard, and the device-side statistics behind them.

Every logged line has :data:`LOG_KEYS`; an objective term that is off is logged as 0. ``data_s`` is
the mean time a step waited for its batches (the host blocked on the loader), ``step_s`` the mean wall
time of a step over the interval, ``global_batch`` the pairs of one optimizer step over all processes.
On resume the lines written after the checkpoint being resumed (work that the restart redoes) are
dropped first, so the file never holds the same step twice.

:class:`StepMeter` keeps an interval's statistics on the training device: nothing is copied to the
host between log steps, and a log step reads everything with one copy (``read``).
"""

from __future__ import annotations

import json
import math
import os
import warnings
from pathlib import Path

import torch
from torch import Tensor

from sbmvtrack.foundation.fileio import write_text_atomic
from sbmvtrack.losses.objective import STAT_KEYS  # the objective's statistics, logged in this order
from sbmvtrack.training.distributed import DistInfo, all_reduce_

LOG_NAME = "train_log.jsonl"
VAL_LOG_NAME = "val_log.jsonl"
LOG_KEYS = ("epoch", "step", *STAT_KEYS, "lr_head", "lr_backbone", "pairs_per_s", "global_batch", "data_s",
            "step_s", "grad_norm", "nan_steps", "overflow_steps")


def _meter_dtype(device: torch.device) -> torch.dtype:
    return torch.float32 if device.type == "mps" else torch.float64  # MPS has no float64


def host_to_device(values: list[float], device: torch.device, dtype: torch.dtype = torch.float64) -> Tensor:
    """A small host list as a device tensor, copied without waiting for the device."""
    return torch.tensor(values, dtype=dtype).to(device, non_blocking=True)


class StepMeter:
    """One rank's statistics since the last log line, all on the device.

    Per step (:meth:`add`) it takes the objective's stats and two device flags, the loss and the
    gradient norm being finite, and returns the step's ``ok`` flag without a host read. A step is
    - *ok*: both finite; its stats enter the interval mean;
    - an *overflow* step: the loss is finite but the gradients are not while a GradScaler runs (fp16):
      the scaler lowers its scale; counted apart, never a reason to stop;
    - a *NaN* step otherwise; ``streak`` counts NaN steps in a row (overflow steps neither extend nor
      break it), ``max_streak`` its largest value since the last read.
    """

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.dtype = _meter_dtype(device)
        self.keys: list[str] | None = None
        zero = torch.zeros((), dtype=self.dtype, device=device)
        self.sums: Tensor | None = None
        self.ok, self.nan, self.overflow = zero.clone(), zero.clone(), zero.clone()
        self.streak, self.max_streak = zero.clone(), zero.clone()
        self.grad_norm = torch.full((), math.nan, dtype=self.dtype, device=device)

    def stats_vector(self, stats: dict) -> Tensor:
        """The objective's stats (0-dim tensors or floats) as one device vector in ``self.keys`` order."""
        if self.keys is None:
            self.keys = list(STAT_KEYS) + sorted(k for k in stats if k not in STAT_KEYS)
        parts = []
        for key in self.keys:
            value = stats.get(key, 0.0)
            if isinstance(value, Tensor):
                parts.append(value.detach().reshape(()).to(self.device, self.dtype))
            else:
                parts.append(host_to_device([float(value)], self.device, self.dtype).reshape(()))
        return torch.stack(parts)

    def add(self, stats_vec: Tensor, loss_finite: Tensor, grads_finite: Tensor, grad_norm: Tensor,
            scaler_enabled: bool) -> Tensor:
        if self.sums is None:
            self.sums = torch.zeros_like(stats_vec)
        ok = loss_finite & grads_finite
        overflow = loss_finite & ~grads_finite if scaler_enabled else torch.zeros_like(ok)
        nan = ~ok & ~overflow
        self.sums += torch.where(ok, stats_vec, torch.zeros_like(stats_vec))
        self.ok += ok
        self.nan += nan
        self.overflow += overflow
        self.streak = torch.where(nan, self.streak + 1, torch.where(ok, torch.zeros_like(self.streak), self.streak))
        self.max_streak = torch.maximum(self.max_streak, self.streak)
        self.grad_norm = grad_norm.detach().to(self.dtype)
        return ok

    def read(self, info: DistInfo, host_max: list[float], extra: list[Tensor] = ()) -> dict:
        """Reduce over the ranks and copy to the host, once. ``host_max`` (host values, e.g. stop flags)
        come back as their maximum over the ranks; ``extra`` (device scalars) come back as they are."""
        n = len(self.keys or [])
        sums = self.sums if self.sums is not None else torch.zeros(n, dtype=self.dtype, device=self.device)
        summed = all_reduce_(torch.cat([sums, self.ok.reshape(1)]), info)
        maxed = all_reduce_(host_to_device(list(host_max) or [0.0], self.device, self.dtype), info, op="max")
        local = torch.stack([self.nan, self.overflow, self.max_streak, self.grad_norm,
                             *[e.detach().reshape(()).to(self.dtype) for e in extra]])
        values = torch.cat([summed, maxed, local]).tolist()  # the one device-to-host copy
        ok_total = values[n]
        stats = {k: (values[i] / ok_total if ok_total else math.nan) for i, k in enumerate(self.keys or [])}
        m = n + 1 + max(1, len(host_max))
        out = {"stats": stats, "host_max": values[n + 1 : n + 1 + len(host_max)], "nan": int(values[m]),
               "overflow": int(values[m + 1]), "max_streak": int(values[m + 2]), "grad_norm": values[m + 3],
               "extra": values[m + 4 :]}
        self._reset()
        return out

    def _reset(self) -> None:
        if self.sums is not None:
            self.sums.zero_()
        self.ok.zero_()
        self.nan.zero_()
        self.overflow.zero_()
        self.max_streak.copy_(self.streak)  # a streak running over the log boundary is still seen

    def state_dict(self) -> dict:
        def host(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.detach().cpu().clone()

        return {"keys": list(self.keys) if self.keys is not None else None, "sums": host(self.sums),
                "ok": host(self.ok), "nan": host(self.nan), "overflow": host(self.overflow),
                "streak": host(self.streak), "max_streak": host(self.max_streak), "grad_norm": host(self.grad_norm)}

    def load_state_dict(self, state: dict) -> None:
        def dev(t: Tensor | None) -> Tensor | None:
            return None if t is None else t.to(self.device, self.dtype)

        self.keys = list(state["keys"]) if state["keys"] is not None else None
        self.sums = dev(state["sums"])
        for name in ("ok", "nan", "overflow", "streak", "max_streak", "grad_norm"):
            setattr(self, name, dev(state[name]))


def _json_value(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN; a log interval made only of skipped steps has no stats
    return value


class TrainLog:
    """Appends JSON lines to ``<run>/<name>`` and mirrors scalars to TensorBoard (under ``tag/``) if asked."""

    def __init__(self, run_dir: str | os.PathLike, resume_step: int | None, tensorboard: bool,
                 name: str = LOG_NAME, tag: str = "train") -> None:
        self.path = Path(run_dir) / name
        self.tag = tag
        if resume_step is not None:
            truncate_log(self.path, resume_step)
        elif self.path.exists():
            self.path.unlink()
        self._file = open(self.path, "a", encoding="utf-8")  # closed in close()
        self._tb = _open_tensorboard(Path(run_dir) / "tensorboard") if tensorboard else None

    def write(self, record: dict) -> None:
        self._file.write(json.dumps({k: _json_value(v) for k, v in record.items()}) + "\n")
        self._file.flush()
        if self._tb is not None:
            for key, value in record.items():
                if key != "step" and isinstance(value, (int, float)) and math.isfinite(value):
                    self._tb.add_scalar(f"{self.tag}/{key}", value, record["step"])

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()


def open_logs(run_dir: Path, resume_step: int | None, tensorboard: bool,
              validation: bool) -> tuple[TrainLog, TrainLog | None]:
    """Rank 0's ``train_log.jsonl`` and, with a validation loader, ``val_log.jsonl`` (resumed past ``resume_step``)."""
    train = TrainLog(run_dir, resume_step, tensorboard)
    val = TrainLog(run_dir, resume_step, tensorboard, VAL_LOG_NAME, "val") if validation else None
    return train, val


def truncate_log(path: Path, last_step: int) -> None:
    """Keep the lines with ``step <= last_step``; a half-written last line (a kill) is dropped too."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(record, dict) and int(record.get("step", -1)) <= last_step:
            kept.append(line)
    write_text_atomic(path, "".join(f"{line}\n" for line in kept))


def read_log(path: str | os.PathLike) -> list[dict]:
    """All records of a ``train_log.jsonl``; a bad line fails naming the file and line."""
    records = []
    for n, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), start=1):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}:{n}: not a JSON line ({err})") from err
    return records


def _open_tensorboard(folder: Path):  # -> SummaryWriter | None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        warnings.warn("train.tensorboard is on but the 'tensorboard' package is not installed; logging to "
                      "train_log.jsonl only", stacklevel=3)
        return None
    return SummaryWriter(log_dir=str(folder))
