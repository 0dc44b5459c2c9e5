"""End-to-end training throughput of the real trainer (data loading, objective, backward, AdamW,
logging) on a config, printed as one JSON object: pairs/s over the steps after a warm-up.

By default: the tiny config on CPU, synthetic data generated into a temp folder, batch 16. On a
GPU machine the same script measures the full config (``--config configs/sbmvtrack.yaml --device
cuda --amp bf16``) and also reports the peak GPU memory. The run directory is a temp folder.

    python benchmarks/bench_train.py [--config configs/sbmvtrack_tiny.yaml] [--steps 30] [--warmup 5]
        [--batch 16] [--workers 2] [--threads N] [--device cpu] [--amp off] [--data DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from sbmvtrack.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch

from sbmvtrack.config import load_config
from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.training.logger import LOG_NAME, read_log
from sbmvtrack.training.trainer import train


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/sbmvtrack_tiny.yaml")
    p.add_argument("--steps", type=int, default=30, help="timed steps (after the warm-up)")
    p.add_argument("--warmup", type=int, default=5, help="untimed first steps")
    p.add_argument("--batch", type=int, default=16, help="global batch")
    p.add_argument("--workers", type=int, default=2, help="data loader workers")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--amp", default="off", choices=["off", "bf16", "fp16"])
    p.add_argument("--data", default=None, help="GOT-10k-layout training folder (default: generate synthetic)")
    return p.parse_args()


def main() -> None:
    args = parse_args()
    apply_policy(args.threads)
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        data = Path(args.data) if args.data else None
        if data is None:
            generate_synthetic(Path(tmp) / "synthetic", n_train=8, n_test=0, seed=0, train_frames=60)
            data = Path(tmp) / "synthetic" / "train"
        total = args.warmup + args.steps
        cfg = load_config(args.config, [
            f"data.datasets=[{{name: got10k, root: '{data}', split: train}}]",
            f"train.batch_size={args.batch}", f"data.pairs_per_epoch={args.batch * total}",
            f"data.num_workers={args.workers}", f"train.device={args.device}", f"train.amp={args.amp}",
            "train.epochs=1", f"train.max_steps={total}", "train.log_every=1",
            "train.ckpt_every_epochs=0", "train.ckpt_every_minutes=0"])
        run_dir = Path(tmp) / "run"
        t0 = time.perf_counter()
        summary = train(cfg, run_dir)
        wall = time.perf_counter() - t0
        records = read_log(run_dir / LOG_NAME)[args.warmup:]
    rates = [r["pairs_per_s"] for r in records]
    out = {
        "benchmark": "train_throughput", "config": args.config, "device": args.device, "amp": args.amp,
        "batch_size": args.batch, "timed_steps": len(rates), "warmup_steps": args.warmup,
        "num_workers": args.workers, "torch_threads": torch.get_num_threads(), "cpu_count": os.cpu_count(),
        "pairs_per_s_median": statistics.median(rates), "pairs_per_s_mean": statistics.fmean(rates),
        "step_s_median": args.batch / statistics.median(rates),
        "wall_s_including_setup": wall, "first_loss": records[0]["loss"] if records else None,
        "machine": platform.processor() or platform.machine(), "torch": torch.__version__,
    }
    if "peak_memory_gib" in summary:
        out["peak_memory_gib"] = summary["peak_memory_gib"]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
