"""The demo recipe at several training seeds (and step budgets), printed as one JSON object: success AUC
per test split and tracker for every run, and the mean and sample s.d. (ddof 1) over the seeds (``sd`` null
with one seed: ``n`` is 1), with the host (``timing.host_stamp``) and each run's host from its demo.json.

    python benchmarks/bench_demo_seeds.py [--seeds 42 43 44] [--scale 1] [--output runs/demo_seeds]
    python benchmarks/bench_demo_seeds.py --seeds 42 --scale 1 2 4 --output runs/demo_budget   # budget curve

Every run is a whole `sbmvtrack demo` (data, training, the validation sweep, both test splits) into
``OUTPUT/x<scale>/seed<seed>``, sharing one data folder. ``--scale k`` trains k times the demo's optimizer
steps (``data.pairs_per_epoch`` x k: the same epochs, warm-up and lr drop). A finished run is reused (its
``metrics.json`` is read again and "reused" printed); the OpenCV baselines do not depend on the seed, so
the first run's are copied into the others' result folders and reused.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import statistics
import sys
from pathlib import Path

from sbmvtrack.foundation.runtime import set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

from sbmvtrack.apps.demo import BAR_TRACKER, TINY, default_config_path, run_demo  # noqa: E402
from sbmvtrack.apps.experiments import FULL  # noqa: E402
from sbmvtrack.foundation.config.loading import load_config  # noqa: E402
from sbmvtrack.foundation.timing import host_stamp  # noqa: E402


def _copy_opencv(first: Path, run: Path) -> None:
    for src in first.glob("results/*/opencv_*"):
        dst = run / src.relative_to(first)
        if not dst.exists():
            shutil.copytree(src, dst)


def one_run(out: Path, data: Path, seed: int, scale: int, first: Path | None) -> dict:
    if (out / "report" / "metrics.json").is_file() and (out / "report" / "demo.json").is_file():
        print(f"[seeds] reused {out}", file=sys.stderr)
    elif first is not None:
        _copy_opencv(first, out)
    pairs = load_config(default_config_path()).data.pairs_per_epoch * scale
    settings = dataclasses.replace(FULL, overrides=(*FULL.overrides, f"train.seed={seed}",
                                                    f"data.pairs_per_epoch={pairs}"))
    run_demo(out, settings, default_config_path(), data_dir=data, from_scratch=True)
    metrics = json.loads((out / "report" / "metrics.json").read_text())
    demo = json.loads((out / "report" / "demo.json").read_text())
    # the host that trained and tracked: a reused run may come from another machine (None: before the stamp)
    return {"seed": seed, "scale": scale, "host": demo.get("host"), "steps": demo["train"].get("steps"),
            "size_rate": demo["size_rate"],
            "val_sweep": demo["val_sweep"],
            "success_auc": {s: {t: m["success_auc"] for t, m in b["trackers"].items()} for s, b in metrics.items()}}


def mean_sd(runs: list[dict]) -> dict:
    out: dict = {}
    for split in runs[0]["success_auc"]:
        out[split] = {}
        for tracker in runs[0]["success_auc"][split]:
            values = [r["success_auc"][split][tracker] for r in runs]
            sd = round(statistics.stdev(values), 2) if len(values) > 1 else None  # no s.d. of one value
            out[split][tracker] = {"mean": round(statistics.fmean(values), 2), "sd": sd, "n": len(values)}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[42, 43, 44])
    p.add_argument("--scale", type=int, nargs="+", default=[1])
    p.add_argument("--output", type=Path, default=Path("runs/demo_seeds"))
    args = p.parse_args()
    runs, first = [], None
    for scale in args.scale:
        for seed in args.seeds:
            out = args.output / f"x{scale}" / f"seed{seed}"
            runs.append(one_run(out, args.output / "data", seed, scale, first))
            first = first or out
    by_scale = {f"x{k}": mean_sd([r for r in runs if r["scale"] == k]) for k in args.scale}
    bar = {k: {s: v[TINY]["mean"] > v[BAR_TRACKER]["mean"] for s, v in blocks.items() if BAR_TRACKER in v}
           for k, blocks in by_scale.items()}
    print(json.dumps({"host": host_stamp(), "seeds": args.seeds, "runs": runs, "mean_sd": by_scale,
                      "bar_met_in_mean": bar, "chosen_rates": [r["size_rate"] for r in runs]}, indent=1,
                     allow_nan=False))


if __name__ == "__main__":
    main()
