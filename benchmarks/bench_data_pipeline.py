"""Training-pair throughput of the data pipeline (decode, crop, augment), per worker process.

Prints one JSON object. By default it generates a small synthetic set in a temporary folder
(``--root OUT`` reuses one written by ``sbmvtrack data synth OUT``) and measures:

- ``single_process``: pairs/s of one process with one thread (= per core), per (template, search) size;
- ``loader``: pairs/s of a DataLoader with ``--workers`` processes, total and per worker.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from sbmvtrack.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

from sbmvtrack.config import DataConfig, DatasetSpec
from sbmvtrack.data.loader import build_train_dataset, build_train_loader
from sbmvtrack.data.synthetic import generate_synthetic


def dataset(root: Path, t: int, s: int, pairs: int, seed: int = 0):
    cfg = DataConfig(datasets=[DatasetSpec(name="synthetic_train", root=str(root))], pairs_per_epoch=pairs)
    return build_train_dataset(cfg, t, s, seed=seed)


def single_process(root: Path, t: int, s: int, pairs: int) -> dict:
    ds = dataset(root, t, s, pairs + 20)
    for i in range(20):  # warm-up: file cache, sequence cache
        ds[pairs + i]
    start = time.perf_counter()
    for i in range(pairs):
        ds[i]
    dt = time.perf_counter() - start
    return {"template": t, "search": s, "pairs": pairs, "seconds": round(dt, 3),
            "pairs_per_s": round(pairs / dt, 1), "images_read": ds.images.reads}


def loader(root: Path, t: int, s: int, pairs: int, workers: int) -> dict:
    ds = dataset(root, t, s, pairs)
    start = time.perf_counter()
    n = sum(len(b["x"]) for b in build_train_loader(ds, batch_size=16, num_workers=workers, seed=0))
    dt = time.perf_counter() - start
    return {"template": t, "search": s, "workers": workers, "pairs": n, "seconds": round(dt, 3),
            "pairs_per_s": round(n / dt, 1), "pairs_per_s_per_worker": round(n / dt / max(1, workers), 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--root", default=None, help="a synthetic set (default: generate one in a temp folder)")
    p.add_argument("--pairs", type=int, default=300)
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args()
    apply_policy(1)  # 1 torch and 1 OpenCV thread: the per-worker setting
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.root) if args.root else Path(tmp) / "synth"
        if args.root is None:
            generate_synthetic(root, n_train=12, n_test=0, seed=0, workers=1)
        sizes = [(128, 256), (64, 128)]
        result = {
            "benchmark": "data_pipeline", "cpu_count": os.cpu_count(), "torch_threads": 1,
            "single_process": [single_process(root, t, s, args.pairs) for t, s in sizes],
            "loader": [loader(root, t, s, args.pairs, args.workers) for t, s in sizes] if args.workers else [],
        }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
