"""End-to-end training throughput of the real trainer (data loading, objective, backward, AdamW,
logging) on a config, printed as one JSON object: pairs/s over the steps after a warm-up, the time a
step waited for data, and on CUDA the peak GPU memory.

By default: the tiny config on CPU, synthetic data generated into a temp folder, batch 16. With
``--baseline REF`` the same measurement also runs on the code of git revision ``REF`` (in a child
process, same data, same machine, one after the other) and the ratio is reported. On a GPU machine
the same script measures the full config (``--config configs/sbmvtrack.yaml --device cuda --amp bf16
[--compile]``); under ``torchrun`` pass ``--data`` and ``--run-dir`` (shared by the ranks).

    python benchmarks/bench_train.py [--config configs/sbmvtrack_tiny.yaml] [--steps 30] [--warmup 5]
        [--batch 16] [--workers 2] [--threads N] [--device cpu] [--amp off] [--compile] [--data DIR]
        [--log-every 1] [--baseline REF]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import _baseline  # first: it sets the thread policy's wait settings before torch loads
from _baseline import apply_policy

from sbmvtrack.data.synthetic.writer import BenchmarkPlan

HERE = Path(__file__).resolve()


def parse_args() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/sbmvtrack_tiny.yaml")
    p.add_argument("--steps", type=int, default=30, help="timed steps (after the warm-up)")
    p.add_argument("--warmup", type=int, default=5, help="untimed first steps")
    p.add_argument("--batch", type=int, default=16, help="pairs per process (train.batch_size)")
    p.add_argument("--workers", type=int, default=2, help="data loader workers")
    p.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's choice)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--amp", default="off", choices=["off", "bf16", "fp16"])
    p.add_argument("--compile", action="store_true", help="train.compile=true (this tree only)")
    p.add_argument("--sync-bn", action="store_true", help="train.sync_bn=true (this tree only; under torchrun)")
    p.add_argument("--log-every", type=int, default=1,
                   help="train.log_every; the pairs/s of an interval is its steps over its wall time")
    p.add_argument("--data", default=None, help="GOT-10k-layout training folder (default: generate synthetic)")
    p.add_argument("--run-dir", default=None, help="run directory (default: a temp folder)")
    p.add_argument("--baseline", default=None, metavar="REF", help="also run git revision REF's trainer")
    p.add_argument("--rounds", type=int, default=2, help="with --baseline: alternating runs of each tree")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    return p.parse_args()


def measure(args: argparse.Namespace, data: Path, run_dir: Path) -> dict:
    """Train ``warmup + steps`` steps with this process's ``sbmvtrack`` and summarize the log."""
    import torch

    from sbmvtrack.foundation.config.loading import load_config
    from sbmvtrack.foundation.runtime import set_threads
    from sbmvtrack.training.logger import LOG_NAME, read_log
    from sbmvtrack.training.trainer import train

    if args.threads:
        set_threads(args.threads)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    total = args.warmup + args.steps
    overrides = [
        f"data.datasets=[{{name: got10k, root: '{data}', split: train}}]",
        f"train.batch_size={args.batch}", f"data.pairs_per_epoch={args.batch * world * total}",
        f"data.num_workers={args.workers}", f"train.device={args.device}", f"train.amp='{args.amp}'",
        "train.epochs=1", f"train.max_steps={total}", f"train.log_every={args.log_every}",
        "train.ckpt_every_epochs=0", "train.ckpt_every_minutes=0"]
    if args.compile:
        overrides.append("train.compile=true")
    if args.sync_bn:
        overrides.append("train.sync_bn=true")
    cfg = load_config(args.config, overrides)
    t0 = time.perf_counter()
    summary = train(cfg, run_dir)
    wall = time.perf_counter() - t0
    records = [r for r in read_log(run_dir / LOG_NAME) if r["step"] > args.warmup] if (run_dir / LOG_NAME).exists() \
        else []
    rates = [r["pairs_per_s"] for r in records]
    out = {
        "config": args.config, "device": args.device, "amp": args.amp, "compile": args.compile,
        "sync_bn": args.sync_bn, "batch_per_process": args.batch, "world_size": world,
        "global_batch": args.batch * world,
        "timed_steps": args.steps, "warmup_steps": args.warmup, "num_workers": args.workers,
        "torch_threads": torch.get_num_threads(), "pairs_per_s_median": statistics.median(rates) if rates else None,
        "step_s_median": statistics.median(r.get("step_s", args.batch * world / r["pairs_per_s"]) for r in records)
        if records else None,
        "wall_s_including_setup": wall, "first_loss": records[0]["loss"] if records else None,
    }
    if records and "data_s" in records[0]:
        out["data_s_median"] = statistics.median(r["data_s"] for r in records)
    if "peak_memory_gib" in summary:
        out["peak_memory_gib"] = summary["peak_memory_gib"]
    return out


def main() -> None:
    args = parse_args()
    if apply_policy is not None:
        apply_policy(args.threads)
    if args.child:  # one measurement with whatever sbmvtrack PYTHONPATH selects
        print(json.dumps(measure(args, Path(args.data), Path(args.run_dir))))
        return
    from sbmvtrack.foundation.config.loading import load_config
    from sbmvtrack.foundation.timing import host_stamp

    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        data = Path(args.data) if args.data else None
        if data is None:
            from sbmvtrack.data.synthetic import generate_synthetic

            generate_synthetic(Path(tmp) / "synthetic", BenchmarkPlan(n_train=8, n_test=0, seed=0, train_frames=60))
            data = Path(tmp) / "synthetic" / "train"
        run_dir = Path(args.run_dir) if args.run_dir else Path(tmp) / "run"
        if not args.baseline:
            current = measure(args, data, run_dir)
        else:  # both trees in child processes, alternating, so that machine load hits both alike
            old = _baseline.baseline_tree(args.baseline, Path(tmp) / "baseline")
            runs: dict[str, list[dict]] = {"current": [], "baseline": []}
            for r in range(args.rounds):
                for name, code in (("current", _baseline.REPO), ("baseline", old)):
                    child = ["--child", "--config", args.config, "--steps", str(args.steps), "--warmup",
                             str(args.warmup), "--batch", str(args.batch), "--workers", str(args.workers),
                             "--device", args.device, "--amp", args.amp, "--log-every", str(args.log_every),
                             "--data", str(data), "--run-dir", str(Path(tmp) / f"{name}_{r}"),
                             *(["--threads", str(args.threads)] if args.threads else []),
                             *(["--compile"] if args.compile and name == "current" else [])]
                    runs[name].append(_baseline.run_child(HERE, child, code))
            current = dict(runs["current"][0], pairs_per_s_runs=[x["pairs_per_s_median"] for x in runs["current"]])
            current["pairs_per_s_median"] = statistics.median(current["pairs_per_s_runs"])
            base = dict(runs["baseline"][0], pairs_per_s_runs=[x["pairs_per_s_median"] for x in runs["baseline"]])
            base["pairs_per_s_median"] = statistics.median(base["pairs_per_s_runs"])
        out = {"benchmark": "train_throughput", "revision": _baseline.revision(), **current,
               "cpu_count": os.cpu_count(), "host": host_stamp(load_config(args.config).train.seed)}
        if args.baseline:
            out["baseline"] = {"revision": _baseline.revision(args.baseline), **base}
            out["pairs_per_s_ratio_vs_baseline"] = round(current["pairs_per_s_median"] / base["pairs_per_s_median"], 3)
    if int(os.environ.get("RANK", "0")) == 0:  # one object also under torchrun
        print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
