"""Training-pair throughput of the data pipeline, and what a sequence costs to load, side by side with
an older revision of the code in the same run. Prints one JSON object.

Measured (synthetic data generated into a temp folder; ``--root OUT`` reuses ``sbmvtrack data synth OUT``):

- ``single_process``: pairs/s of one process with one thread (= per core) at the paper's 128/256 crops;
- ``epochs``: pairs/s over ``--epochs`` short epochs the way the trainer iterates them (set the epoch,
  run the loader through), with persistent workers (this tree's default), with workers restarted every
  epoch (``data.persistent_workers: false``, this tree) and with the ``--baseline`` revision's loader;
- ``sequence_load``: ms to read one long sequence (annotation parse + frame paths, the work a loader
  worker does on a sequence-cache miss) for this tree and the baseline, on a GOT-10k-layout folder of
  ``--long-frames``-frame sequences (empty frame files: only names and annotations are read).

    python benchmarks/bench_data_pipeline.py [--pairs 192] [--workers 2] [--epochs 4] [--baseline REF]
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


# ----------------------------------------------------------------------------------------------
# Measurements (run in child processes, on either revision's code)
# ----------------------------------------------------------------------------------------------


def _dataset(root: str, t: int, s: int, pairs: int):
    from sbmvtrack.data.loader import build_train_dataset
    from sbmvtrack.foundation.config.schema import DataConfig, DatasetSpec, ModelConfig

    cfg = DataConfig(datasets=[DatasetSpec(name="synthetic_train", root=root)], pairs_per_epoch=pairs)
    return build_train_dataset(cfg, ModelConfig(template_size=t, search_size=s), seed=0)


def child_single(root: str, pairs: int) -> dict:
    ds = _dataset(root, 128, 256, pairs + 20)
    for i in range(20):  # warm-up: file cache, sequence cache
        ds[pairs + i]
    start = time.perf_counter()
    for i in range(pairs):
        ds[i]
    dt = time.perf_counter() - start
    return {"template": 128, "search": 256, "pairs": pairs, "pairs_per_s": round(pairs / dt, 1)}


def child_epochs(root: str, pairs: int, workers: int, epochs: int, persistent: bool) -> dict:
    from sbmvtrack.data.loader import LoaderSettings, build_train_loader

    ds = _dataset(root, 128, 256, pairs)
    loader = build_train_loader(ds, LoaderSettings(16, workers, 0, persistent_workers=persistent))
    times, n = [], 0
    start = time.perf_counter()
    for epoch in range(epochs):
        t0 = time.perf_counter()
        ds.set_epoch(epoch)
        if hasattr(loader.sampler, "set_epoch"):
            loader.sampler.set_epoch(epoch)
        n += sum(len(b["x"]) for b in loader)
        times.append(time.perf_counter() - t0)
    total = time.perf_counter() - start
    return {"persistent_workers": persistent, "pairs": n,
            "pairs_per_s": round(n / total, 1), "epoch_s": [round(t, 3) for t in times]}


def child_sequence_load(root: str, repeats: int) -> dict:
    from sbmvtrack.data.datasets import build_dataset

    ds = build_dataset("got10k", root, split="train")
    names = ds.sequence_names()
    per_pass = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        frames = sum(len(ds.get_sequence(n).frames) for n in names)
        per_pass.append((time.perf_counter() - t0) / len(names))
    return {"sequences": len(names), "frames_per_sequence": frames // len(names),
            "ms_per_sequence": round(1e3 * statistics.median(per_pass), 3)}


# ----------------------------------------------------------------------------------------------
# The parent: data, children, one JSON object
# ----------------------------------------------------------------------------------------------


def write_long_sequences(root: Path, sequences: int, frames: int) -> Path:
    """GOT-10k layout, ``frames`` empty frame files and full annotations per sequence."""
    split = root / "train"
    names = [f"GOT-10k_Train_{i + 1:06d}" for i in range(sequences)]
    for i, name in enumerate(names):
        folder = split / name
        folder.mkdir(parents=True)
        for k in range(frames):
            (folder / f"{k + 1:08d}.jpg").touch()
        rows = "".join(f"{10.5 + k % 7:.4f},{20.25 + i:.4f},{30.0 + k % 5:.4f},{40.125:.4f}\n" for k in range(frames))
        (folder / "groundtruth.txt").write_text(rows)
        (folder / "absence.label").write_text("".join(f"{int(k % 50 == 0)}\n" for k in range(frames)))
        (folder / "cover.label").write_text("".join(f"{1 + k % 8}\n" for k in range(frames)))
    (split / "list.txt").write_text("".join(f"{n}\n" for n in names))
    return root


def run(code: Path, *args: object) -> dict:
    return _baseline.run_child(HERE, ["--child", *map(str, args)], code)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", default=None, help="a synthetic set (default: generate one in a temp folder)")
    p.add_argument("--pairs", type=int, default=192, help="pairs per epoch (epochs) / timed pairs (single)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--long-sequences", type=int, default=8)
    p.add_argument("--long-frames", type=int, default=2500, help="frames per long sequence (LaSOT: ~2500)")
    p.add_argument("--baseline", default=None, metavar="REF", help="git revision to compare with (e.g. main)")
    p.add_argument("--child", nargs="+", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if apply_policy is not None:
        apply_policy(1)  # 1 torch and 1 OpenCV thread: the per-worker setting
    if args.child:
        kind, *rest = args.child
        fn = {"single": lambda r, n: child_single(r, int(n)),
              "epochs": lambda r, n, w, e, pw: child_epochs(r, int(n), int(w), int(e), pw == "1"),
              "sequence_load": lambda r, k: child_sequence_load(r, int(k))}[kind]
        from sbmvtrack.foundation.runtime import set_threads

        set_threads(1)
        print(json.dumps(fn(*rest)))
        return
    with tempfile.TemporaryDirectory(prefix="bench_data_") as tmp:
        from sbmvtrack.data.synthetic import generate_synthetic
        from sbmvtrack.foundation.timing import host_stamp

        root = Path(args.root) if args.root else Path(tmp) / "synth"
        if args.root is None:
            generate_synthetic(root, BenchmarkPlan(n_train=12, n_test=0, seed=0), workers=1)
        long_root = write_long_sequences(Path(tmp) / "long", args.long_sequences, args.long_frames)
        here = _baseline.REPO
        epochs = (str(root), args.pairs, args.workers, args.epochs)
        result = {
            "benchmark": "data_pipeline", "host": host_stamp(0), "cpu_count": os.cpu_count(), "torch_threads": 1,
            "revision": _baseline.revision(), "baseline": None,
            "single_process": run(here, "single", root, args.pairs),
            "epochs": {"persistent": run(here, "epochs", *epochs, 1), "restarted": run(here, "epochs", *epochs, 0)},
            "sequence_load": {"current": run(here, "sequence_load", long_root / "train", 3)},
        }
        if args.baseline:
            old = _baseline.baseline_tree(args.baseline, Path(tmp) / "baseline")
            result["baseline"] = _baseline.revision(args.baseline)
            result["epochs"]["baseline"] = run(old, "epochs", *epochs, 0)
            result["sequence_load"]["baseline"] = run(old, "sequence_load", long_root / "train", 3)
    ep = result["epochs"]
    result["ratios"] = {"persistent_vs_restarted_pairs_per_s": round(
        ep["persistent"]["pairs_per_s"] / ep["restarted"]["pairs_per_s"], 2)}
    if args.baseline:
        result["ratios"]["persistent_vs_baseline_pairs_per_s"] = round(
            ep["persistent"]["pairs_per_s"] / ep["baseline"]["pairs_per_s"], 2)
        seq = result["sequence_load"]
        result["ratios"]["sequence_load_speedup_vs_baseline"] = round(
            seq["baseline"]["ms_per_sequence"] / seq["current"]["ms_per_sequence"], 2)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
