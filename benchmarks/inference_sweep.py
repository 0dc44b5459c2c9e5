"""The tracker's inference settings for one checkpoint, chosen on validation: each candidate changes one
setting of the paper's inference (``tracker.*``), is tracked on the photo and synthetic *validation* splits,
and the candidate with the best mean validation success AUC (each benchmark counts once; ties go to the
paper's inference) is then tracked on the *test* splits beside the paper's inference. Prints one JSON object
with every candidate's validation scores; results are cached per candidate under ``--out`` and reused only
under the same identity (config, checkpoint hash, data).

    python benchmarks/inference_sweep.py --checkpoint sbmvtrack/weights/sbmvtrack_release.pt
    python benchmarks/inference_sweep.py --checkpoint sbmvtrack/weights/sbmvtrack_release.pt --large-val

``--large-val`` chooses on the larger validation splits (``experiments.LARGE_VAL``: 64 photo and 32 synthetic
sequences, the demo's 16 and 8 among them) and gives each candidate's paired per-sequence difference to the
paper's inference (mean +- s.e.); the test splits are the demo's either way.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sbmvtrack.analysis.metrics import paired_difference
from sbmvtrack.apps.demo import make_data
from sbmvtrack.apps.experiments import FULL, large_val_roots, split_evaluation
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
    # The search region's side in target sizes (trained at 4 with a scale jitter of 0.5): a smaller region
    # holds fewer distractors and shows the target over more score cells, a larger one loses it less often.
    "search_factor_3.5": {"model.search_factor": 3.5},
    "search_factor_4.5": {"model.search_factor": 4.5},
    # How strongly the window holds the peak near the previous position (jumps to distractors, docs).
    "window_power_2": {"tracker.window_power": 2.0},
    "window_power_0.5": {"tracker.window_power": 0.5},
}
BENCHMARKS = ("photo", "synthetic")


def _track(cfg, ckpt: Path, root: Path, results: Path) -> tuple[float, dict[str, float]]:
    """Success AUC (%) on the split ``root``, in all and per sequence."""
    ev = split_evaluation(cfg, ckpt, root, results)
    return round(100.0 * ev.summary.success_auc, 2), {n: 100.0 * e.success_auc for n, e in ev.sequences.items()}


def main() -> int:
    set_threads(1)  # one-thread figures, as the tracker ships
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, default=Path("runs/demo/data"), help="the demo's benchmarks (made if missing)")
    p.add_argument("--out", type=Path, default=Path("runs/inference_sweep"))
    p.add_argument("--candidates", default=",".join(CANDIDATES), help="comma-separated names of CANDIDATES")
    p.add_argument("--large-val", action="store_true", help="choose on the larger validation splits (LARGE_VAL)")
    p.add_argument("--large-val-data", type=Path, default=Path("runs/release_eval/large_val"),
                   help="where the larger validation splits are made (reused when the same)")
    args = p.parse_args()
    names = [n for n in args.candidates.split(",") if n]
    unknown = sorted(set(names) - set(CANDIDATES))
    if unknown:
        p.error(f"unknown candidate(s): {', '.join(unknown)}")
    if PAPER not in names:
        names.insert(0, PAPER)
    data, _ = make_data(args.data, FULL)
    val_roots = large_val_roots(args.large_val_data) if args.large_val else data
    val_split = "large_val" if args.large_val else "val"
    _, base = load_inference_model(args.checkpoint)
    out = args.out / args.checkpoint.stem
    val: dict[str, dict] = {}
    per_sequence: dict[str, dict[str, dict[str, float]]] = {}
    for name in names:
        cfg = derive(base, CANDIDATES[name])
        val[name], per_sequence[name] = {}, {}
        for b in BENCHMARKS:
            val[name][f"{b}_val"], per_sequence[name][b] = _track(cfg, args.checkpoint, val_roots[b] / "val",
                                                                  out / name / f"{b}_{val_split}")
        val[name]["mean"] = round(sum(val[name][f"{b}_val"] for b in BENCHMARKS) / len(BENCHMARKS), 2)
    for name in names:  # paired per sequence against the paper's inference: is a lead more than noise?
        val[name]["minus_paper"] = {}
        for b in BENCHMARKS:
            mean, se = paired_difference(per_sequence[name][b], per_sequence[PAPER][b])
            val[name]["minus_paper"][b] = {"mean": round(mean, 2), "se": round(se, 2)}
    chosen = max(names, key=lambda n: (val[n]["mean"], n == PAPER))
    test = {name: {f"{b}_test": _track(derive(base, CANDIDATES[name]), args.checkpoint, data[b] / "test",
                                       out / name / f"{b}_test")[0] for b in BENCHMARKS}
            for name in dict.fromkeys([PAPER, chosen])}
    print(json.dumps({"host": host_stamp(), "checkpoint": str(args.checkpoint),
                      "checkpoint_sha256": file_sha256(args.checkpoint), "validation_split": val_split,
                      "candidates": CANDIDATES, "validation": val, "chosen_on_validation": chosen, "test": test},
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
