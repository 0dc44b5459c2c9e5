"""The tracker's inference settings for one checkpoint, chosen on validation: each candidate changes one
setting of the paper's inference (``tracker.*``), is tracked on the photo and synthetic *validation* splits,
and the candidate with the best mean validation success AUC (each benchmark counts once; ties go to the
paper's inference) is then tracked on the *test* splits beside the paper's inference. Prints one JSON object
with every candidate's validation scores; results are cached per candidate under ``--out`` and reused only
under the same identity (config, checkpoint hash, data).

    python benchmarks/inference_sweep.py --checkpoint sbmvtrack/weights/sbmvtrack_release.pt
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sbmvtrack.apps.demo import make_data
from sbmvtrack.apps.experiments import FULL, split_success_auc
from sbmvtrack.foundation.config.loading import derive
from sbmvtrack.foundation.runtime import set_threads
from sbmvtrack.foundation.timing import host_stamp
from sbmvtrack.models.checkpoint import load_inference_model
from sbmvtrack.models.pretrained import file_sha256

PAPER = "paper"
CANDIDATES: dict[str, dict] = {  # one setting changed at a time from the paper's inference
    PAPER: {},
    "size_update_rate_0.5": {"tracker.size_update_rate": 0.5},
    "size_update_rate_0.25": {"tracker.size_update_rate": 0.25},
    "no_hann_window": {"tracker.hann_window": False},
    "no_template_update": {"tracker.update_threshold": 2.0},  # a confidence never reaches 2
    # The release model's windowed peak stays below 0.6 (its score logit saturates), so the paper's 0.7
    # never replaces Z2: lower thresholds let the update run.
    "update_threshold_0.5": {"tracker.update_threshold": 0.5},
    "update_threshold_0.55": {"tracker.update_threshold": 0.55},
    "update_every_10": {"tracker.update_interval": 10},
}
BENCHMARKS = ("photo", "synthetic")


def _auc(cfg, ckpt: Path, root: Path, results: Path) -> float:
    return round(split_success_auc(cfg, ckpt, root, results), 2)


def main() -> int:
    set_threads(1)  # one-thread figures, as the tracker ships
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, default=Path("runs/demo/data"), help="the demo's benchmarks (made if missing)")
    p.add_argument("--out", type=Path, default=Path("runs/inference_sweep"))
    p.add_argument("--candidates", default=",".join(CANDIDATES), help="comma-separated names of CANDIDATES")
    args = p.parse_args()
    names = [n for n in args.candidates.split(",") if n]
    unknown = sorted(set(names) - set(CANDIDATES))
    if unknown:
        p.error(f"unknown candidate(s): {', '.join(unknown)}")
    if PAPER not in names:
        names.insert(0, PAPER)
    data, _ = make_data(args.data, FULL)
    _, base = load_inference_model(args.checkpoint)
    out = args.out / args.checkpoint.stem
    val: dict[str, dict[str, float]] = {}
    for name in names:
        cfg = derive(base, CANDIDATES[name])
        val[name] = {f"{b}_val": _auc(cfg, args.checkpoint, data[b] / "val", out / name / f"{b}_val")
                     for b in BENCHMARKS}
        val[name]["mean"] = round(sum(val[name].values()) / len(BENCHMARKS), 2)
    chosen = max(names, key=lambda n: (val[n]["mean"], n == PAPER))
    test = {name: {f"{b}_test": _auc(derive(base, CANDIDATES[name]), args.checkpoint, data[b] / "test",
                                          out / name / f"{b}_test") for b in BENCHMARKS}
            for name in dict.fromkeys([PAPER, chosen])}
    print(json.dumps({"host": host_stamp(), "checkpoint": str(args.checkpoint),
                      "checkpoint_sha256": file_sha256(args.checkpoint), "candidates": CANDIDATES,
                      "validation": val, "chosen_on_validation": chosen, "test": test}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
