"""What a run shows of its progress: the progress bar, the periodic ``train_log.jsonl`` line built from
a log step's statistics, and the end-of-run summary (``summary.json`` and the few lines printed).
The files themselves are written by training/logger.py.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from tqdm import tqdm

from sbmvtrack.losses.objective import STAT_KEYS
from sbmvtrack.training.resume import RunProgress
from sbmvtrack.training.scale import BatchPlan
from sbmvtrack.training.schedule import BACKBONE_GROUP, HEAD_GROUP

# ----------------------------------------------------------------------------------------------
# The bar and the log line
# ----------------------------------------------------------------------------------------------


def progress_bar(total: int, initial: int, name: str, enabled: bool) -> tqdm:
    """Rank 0's bar over the run's optimizer steps (a resumed run starts it at its step)."""
    return tqdm(total=total, initial=initial, desc=f"train {name}", unit="step", disable=not enabled,
                dynamic_ncols=True, mininterval=1.0)


def show_record(bar: tqdm, record: dict) -> None:
    """A log line's loss, r_ew and head LR beside the bar (drawn at its next refresh)."""
    bar.set_postfix(loss=f"{record['loss'] or math.nan:.4f}", r_ew=f"{record['r_ew'] or math.nan:.3f}",
                    lr=f"{record['lr_head']:.2e}", refresh=False)


class Interval:
    """The steps since the last log line, their wall time and how long they waited for data."""

    def __init__(self) -> None:
        self.restart()

    def restart(self) -> None:
        self.start, self.steps, self.data_wait = time.monotonic(), 0, 0.0

    def close(self) -> tuple[int, float]:
        """(steps, seconds) of the interval, never zero, and a new interval begins."""
        steps, elapsed = max(self.steps, 1), max(time.monotonic() - self.start, 1e-9)
        self.restart()
        return steps, elapsed


def log_record(epoch: int, progress: RunProgress, read: dict, lrs: dict[str, float], steps: int,
               elapsed: float, global_batch: int) -> dict:
    """One ``train_log.jsonl`` line from a :meth:`StepMeter.read` result ``read`` over ``steps`` steps
    in ``elapsed`` seconds; its last ``host_max`` value is the slowest rank's data wait, its ``extra``
    the loss scale when a GradScaler runs."""
    stats = read["stats"]
    record = {"epoch": epoch, "step": progress.step}
    record.update({k: stats.get(k, 0.0) for k in STAT_KEYS})
    record.update({k: v for k, v in stats.items() if k not in record})
    record.update({"lr_head": lrs[HEAD_GROUP], "lr_backbone": lrs[BACKBONE_GROUP],
                   "pairs_per_s": steps * global_batch / elapsed, "global_batch": global_batch,
                   "data_s": read["host_max"][-1] / steps, "step_s": elapsed / steps,
                   "grad_norm": read["grad_norm"], "nan_steps": progress.nan_total,
                   "overflow_steps": progress.overflow_total})
    if read["extra"]:
        record["loss_scale"] = read["extra"][0]
    return record


# ----------------------------------------------------------------------------------------------
# The summary
# ----------------------------------------------------------------------------------------------


def run_summary(name: str, run_dir: Path, plan: BatchPlan, progress: RunProgress, *, steps: int, seconds: float,
                interrupted: bool, stop_reason: str, checkpoint: Path | None, resumed_from: Path | None) -> dict:
    """``summary.json`` of a session that trained ``steps`` steps in ``seconds``."""
    return {
        "name": name, "run_dir": str(run_dir), "steps": progress.step, "steps_this_session": steps,
        "epochs_done": progress.step / plan.iters_per_epoch, "iters_per_epoch": plan.iters_per_epoch,
        "world_size": plan.processes, "batch_size": plan.per_process,
        "accum_steps": plan.accum_steps, "global_batch": plan.global_batch, "lr_factor": plan.lr_factor,
        "seconds": seconds, "pairs_per_s": steps * plan.global_batch / seconds if seconds > 0 else 0.0,
        "nan_steps": progress.nan_total, "overflow_steps": progress.overflow_total,
        "interrupted": interrupted, "stop_reason": stop_reason,
        "first_log": progress.first_log, "last_log": progress.last_log, "last_val": progress.last_val,
        # not latest_checkpoint(): a newer file may be one that --resume skipped as unreadable
        "checkpoint": str(checkpoint) if checkpoint else None,
        "resumed_from": str(resumed_from) if resumed_from else None,
    }


def fmt_duration(seconds: float) -> str:
    """'1h02m03s', or '2m03s' under an hour."""
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def format_summary(s: dict) -> str:
    """The summary's headline, loss trend, skipped steps, validation loss and output files."""
    state = "stopped (signal)" if s["interrupted"] else f"finished ({s['stop_reason']})"
    lines = [f"training {state}: {s['name']}, step {s['steps']} ({s['epochs_done']:.2f} epochs), "
             f"{s['steps_this_session']} steps in {fmt_duration(s['seconds'])}, {s['pairs_per_s']:.1f} pairs/s, "
             f"{s['world_size']} process(es), global batch {s['global_batch']}"]
    first, last = s["first_log"], s["last_log"]
    if first and last:
        lines.append(f"  loss {first['loss']:.4f} (step {first['step']}) -> {last['loss']:.4f} (step {last['step']});"
                     f" r_ew {first['r_ew']:.4f} -> {last['r_ew']:.4f}")
    lines.append(f"  skipped NaN/Inf steps: {s['nan_steps']}" + (
        f"; fp16 overflow steps (skipped, scale lowered): {s['overflow_steps']}" if s.get("overflow_steps") else ""))
    if s.get("last_val"):
        lines.append(f"  validation loss at step {s['last_val']['step']}: {s['last_val']['loss']:.4f}")
    if "peak_memory_gib" in s:
        lines.append(f"  peak GPU memory: {s['peak_memory_gib']:.2f} GiB")
    lines.append(f"  checkpoint: {s['checkpoint']}")
    if s.get("model"):
        lines.append(f"  inference weights: {s['model']}")
    if s["interrupted"]:
        lines.append(f"  continue with: sbmvtrack train CONFIG --output {s['run_dir']} --resume")
    return "\n".join(lines)
