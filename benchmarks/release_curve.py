"""Learning curves of a training run: by checkpoint, the one-step figures and success AUC on the photo and
synthetic benchmarks (the demo's data). Prints one JSON object; each checkpoint's row is cached beside the
run (``<out>/<checkpoint>.json``) and reused only under the same identity (checkpoint hash, data manifests).

    python benchmarks/release_curve.py --run runs/release            # every checkpoint in the run
    python benchmarks/release_curve.py --checkpoint sbmvtrack/weights/sbmvtrack_release.pt
    python benchmarks/release_curve.py --run runs/release --large-val   # the choice of checkpoint

``--train-auc`` tracks the photo training sequences of the one-step figure (the first TRAIN_SEQUENCES of
the demo's photo training split, copied as a split of their own), for the training column of the curves.

``--large-val`` tracks only the larger validation splits (experiments.LARGE_VAL: 64 photo and 32 synthetic sequences
of the same generators and seed, the demo's 16 and 8 among them), and prints each checkpoint's paired
difference to the best one (mean +- standard error over sequences): the demo's validation splits are too
small to tell the release run's checkpoints apart. ``--val-set fresh`` does the same on experiments.FRESH_VAL
(128 photo and 64 synthetic sequences of seed 1, none of them tracked for an earlier choice).

``--fit`` prints the one-step figures on a larger sample than the curves' (every photo training sequence of
the demo, not the first TRAIN_SEQUENCES, and the photo validation split of ``--val-set``), with staying put on
the same frame pairs.

Which split is which: the photo *train* split is made of the training photos (the release data draws its
collages from the same photos); *val* is where settings are chosen; *test* is reported, never chosen on.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from sbmvtrack.analysis.metrics import paired_difference
from sbmvtrack.apps.demo import make_data
from sbmvtrack.apps.experiments import (
    FULL,
    MANIFEST_NAMES,
    ONE_STEP_STRIDE,
    VALIDATION_SETS,
    data_manifest,
    json_cache,
    one_step_pairs_cached,
    split_evaluation,
    split_success_auc,
    validation_set_roots,
)
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.evaluation.diagnostics import one_step_tracking
from sbmvtrack.foundation.runtime import set_threads
from sbmvtrack.foundation.timing import host_stamp, kernel_stamp
from sbmvtrack.models.checkpoint import checkpoint_config, list_checkpoints, load_inference_model
from sbmvtrack.models.pretrained import file_sha256

ONE_STEP = {"photo_train": ("photo", "train"), "photo_val": ("photo", "val"), "synthetic_val": ("synthetic", "val")}
AUC = {"photo_val": ("photo", "val"), "photo_test": ("photo", "test"),
       "synthetic_val": ("synthetic", "val"), "synthetic_test": ("synthetic", "test")}
TRAIN_SEQUENCES = 24  # photo training sequences in the one-step figure (of 200)


def results_dir(out: Path, ckpt: Path, split: str) -> Path:
    """Where ``ckpt``'s tracking results on ``split`` are kept. A results folder is rebuilt when its split
    changes, so every split tracked here has a name of its own: the demo's ``photo_val`` and the larger
    validation split's ``large_photo_val`` are different sequences."""
    return out / "results" / ckpt.stem / split


def row_identity(ckpt: Path, data: object, **extra: object) -> dict:
    """What a cached row depends on: the weights (by hash), the data and the CPU kernels that track it
    (the same checkpoint tracks other boxes on other kernels), and ``extra``."""
    return {"checkpoint_sha256": file_sha256(ckpt), "data": data, "kernels": kernel_stamp(), **extra}


def large_val_split(bench: str, val_set: str = "large") -> str:
    return f"{val_set}_{bench}_val"


def _split_root(data: dict[str, Path], bench: str, split: str) -> Path:
    return data[bench] / split


def checkpoint_row(ckpt: Path, data: dict[str, Path], out: Path, auc_splits: list[str]) -> dict:
    model, cfg = load_inference_model(ckpt)
    row: dict = {"checkpoint": ckpt.name, "one_step": {}, "success_auc": {}}
    for name, (bench, split) in ONE_STEP.items():
        if split == "train":
            sequences = list(build_dataset("synthetic_train", data[bench]))[:TRAIN_SEQUENCES]
        else:
            sequences = list(build_dataset("synthetic", _split_root(data, bench, split)))
        row["one_step"][name] = one_step_tracking(model, cfg, sequences, stride=ONE_STEP_STRIDE).to_dict()
    for name in auc_splits:
        bench, split = AUC[name]
        root = _split_root(data, bench, split)
        row["success_auc"][name] = round(split_success_auc(cfg, ckpt, root, results_dir(out, ckpt, name)), 2)
    return row


def training_subset(photo: Path, out: Path, count: int = TRAIN_SEQUENCES) -> Path:
    """The first ``count`` sequences of the photo training split (GOT-10k layout), the one-step figure's,
    copied to ``out`` with the set's manifest, so that the runner tracks them as a whole split; remade
    when the source's manifest or the names change."""
    split = build_dataset("synthetic_train", photo)  # the GOT-10k reader: its split folder is ``base``
    names = split.sequence_names()[:count]
    stamp = json.dumps({"names": names, "manifest": data_manifest(photo)})
    if (out / "subset.json").is_file() and (out / "subset.json").read_text(encoding="utf-8") == stamp:
        return out
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    for name in names:
        shutil.copytree(split.base / name, tmp / name)
    (tmp / "list.txt").write_text("\n".join(names) + "\n", encoding="utf-8")
    shutil.copy2(photo / MANIFEST_NAMES[0], tmp / MANIFEST_NAMES[0])  # results name the set they came from
    (tmp / "subset.json").write_text(stamp, encoding="utf-8")
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return out


def train_auc_rows(ckpts: list[Path], photo: Path, out: Path) -> list[dict]:
    """Each checkpoint's success AUC (%) on the photo training sequences of the one-step figure."""
    subset = training_subset(photo, out / "photo_train_subset")
    rows = []
    for ckpt in ckpts:
        identity = row_identity(ckpt, data_manifest(photo), train_sequences=TRAIN_SEQUENCES)

        def row(c: Path = ckpt) -> dict:
            results = results_dir(out, c, "photo_train")
            auc = split_success_auc(checkpoint_config(c), c, subset, results, "synthetic_train")
            return {"checkpoint": c.name, "photo_train_auc": round(auc, 2)}

        rows.append(json_cache(out / f"{ckpt.stem}.photo_train.json", identity, f"photo-train row {ckpt.name}", row)[0])
    return rows


def large_val_row(ckpt: Path, roots: dict[str, Path], out: Path, val_set: str = "large") -> dict:
    """Success AUC (%) of ``ckpt`` on each validation split of ``val_set``, in all and per sequence."""
    cfg = checkpoint_config(ckpt)
    row: dict = {"checkpoint": ckpt.name, "success_auc": {}, "per_sequence": {}}
    for bench, root in roots.items():
        ev = split_evaluation(cfg, ckpt, root / "val", results_dir(out, ckpt, large_val_split(bench, val_set)))
        row["success_auc"][bench] = round(100.0 * ev.summary.success_auc, 2)
        row["per_sequence"][bench] = {n: round(100.0 * s.success_auc, 3) for n, s in ev.sequences.items()}
    row["success_auc"]["mean"] = round(sum(row["success_auc"][b] for b in roots) / len(roots), 2)
    return row


def large_val_rows(ckpts: list[Path], roots: dict[str, Path], out: Path, val_set: str = "large") -> dict:
    """Every checkpoint's row on the validation set ``val_set`` (its folders ``roots``), the best by mean AUC,
    and each one's paired difference to it."""
    manifests = {b: data_manifest(root) for b, root in roots.items()}
    rows = []
    for ckpt in ckpts:
        identity = row_identity(ckpt, manifests)
        row, _ = json_cache(out / f"{ckpt.stem}.{val_set}_val.json", identity, f"{val_set}-val row {ckpt.name}",
                            lambda c=ckpt: large_val_row(c, roots, out, val_set))
        rows.append(row)
    best = max(rows, key=lambda r: r["success_auc"]["mean"])
    for row in rows:
        row["minus_best"] = {}
        for b in roots:
            mean, se = paired_difference(row["per_sequence"][b], best["per_sequence"][b])
            row["minus_best"][b] = {"mean": round(mean, 2), "se": round(se, 2)}
    return {"best": best["checkpoint"], "rows": rows}


def fit_rows(ckpts: list[Path], photo: Path, val_photo: Path, out: Path, val_set: str) -> list[dict]:
    """Each checkpoint's one-step figures (every ONE_STEP_STRIDE-th pair) on every photo training sequence in
    ``photo`` and on the photo validation split ``val_photo``, with staying put on the same pairs."""
    splits = {"photo_train_all": (photo, "synthetic_train"), f"{val_set}_photo_val": (val_photo / "val", "synthetic")}
    manifests = {"photo": data_manifest(photo), "val_photo": data_manifest(val_photo)}
    rows = []
    for ckpt in ckpts:
        def row(c: Path = ckpt) -> dict:  # the pairs are kept for one_step_breakdown.py, which splits the same gain
            return {"checkpoint": c.name, "one_step": {
                name: one_step_pairs_cached(c, root, reader, out, name, ONE_STEP_STRIDE).summary().to_dict()
                for name, (root, reader) in splits.items()}}

        identity = row_identity(ckpt, manifests, stride=ONE_STEP_STRIDE)
        rows.append(json_cache(out / f"{ckpt.stem}.{val_set}_fit.json", identity, f"fit row {ckpt.name}", row)[0])
    return rows


def cache_clash(ckpts: list[Path], out: Path) -> str | None:
    """Why ``ckpts`` cannot be cached in ``out``, or None. Rows and tracking results are kept under each
    checkpoint's file name, so two files of one name (say, two runs' ``ckpt_e0002_s000002000.pt``) would
    overwrite each other's hours of tracking: refused, naming both."""
    stems: dict[str, Path] = {}
    for ckpt in ckpts:
        if ckpt.stem in stems and stems[ckpt.stem].resolve() != ckpt.resolve():
            return f"{ckpt} and {stems[ckpt.stem]} have the same file name; copy one to another name"
        stems[ckpt.stem] = ckpt
        sha = file_sha256(ckpt)
        for id_file in sorted(out.glob(f"{ckpt.stem}.*identity.json")):
            stored = json.loads(id_file.read_text(encoding="utf-8")).get("checkpoint_sha256")
            if stored not in (None, sha):
                return (f"{id_file} holds the row of another checkpoint named {ckpt.name} (sha256 {stored[:12]}..., "
                        f"this one {sha[:12]}...): pass --out to another folder, or copy {ckpt} to another name")
    return None


def main() -> int:
    set_threads(1)  # the figures are one-thread figures, as the tracker ships
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=Path, default=None, help="training run folder (its checkpoints/)")
    p.add_argument("--checkpoint", type=Path, action="append", default=[], help="a checkpoint (repeatable)")
    p.add_argument("--data", type=Path, default=Path("runs/demo/data"), help="the demo's benchmarks (made if missing)")
    p.add_argument("--out", type=Path, default=None, help="cache folder (default: <run>/curve or runs/curve)")
    p.add_argument("--auc", default=",".join(AUC), help=f"comma-separated splits to track ({', '.join(AUC)})")
    p.add_argument("--large-val", action="store_true",
                   help="track only the larger validation splits (experiments.LARGE_VAL), to choose a checkpoint")
    p.add_argument("--val-set", choices=sorted(VALIDATION_SETS), default="large",
                   help="the validation set of --large-val and --fit (experiments.VALIDATION_SETS)")
    p.add_argument("--large-val-data", type=Path, default=None,
                   help="where the validation set is made, reused when the same (default runs/release_eval/<set>_val)")
    p.add_argument("--fit", action="store_true",
                   help="only the one-step figures on every photo training sequence and on --val-set's photo split")
    p.add_argument("--train-auc", action="store_true",
                   help=f"track only the {TRAIN_SEQUENCES} photo training sequences of the one-step figure")
    args = p.parse_args()
    ckpts = list(args.checkpoint) + (list_checkpoints(args.run) if args.run else [])
    if not ckpts:
        p.error("no checkpoint: give --run or --checkpoint")
    auc_splits = [s for s in args.auc.split(",") if s]
    unknown = sorted(set(auc_splits) - set(AUC))
    if unknown:
        p.error(f"unknown --auc split(s): {', '.join(unknown)}")
    out = args.out or ((args.run / "curve") if args.run else Path("runs/curve"))
    clash = cache_clash(ckpts, out)
    if clash:
        p.error(clash)
    if args.large_val:
        roots = validation_set_roots(args.val_set, args.large_val_data)
        print(json.dumps({"host": host_stamp(), **large_val_rows(ckpts, roots, out, args.val_set)}, indent=1))
        return 0
    data, _ = make_data(args.data, FULL)  # announces "reused" or "new" itself
    if args.fit:
        val_photo = validation_set_roots(args.val_set, args.large_val_data)["photo"]
        rows = fit_rows(ckpts, data["photo"], val_photo, out, args.val_set)
        print(json.dumps({"host": host_stamp(), "rows": rows}, indent=1))
        return 0
    if args.train_auc:
        print(json.dumps({"host": host_stamp(), "rows": train_auc_rows(ckpts, data["photo"], out)}, indent=1))
        return 0
    manifests = {b: data_manifest(root) for b, root in data.items()}
    rows = []
    for ckpt in ckpts:
        identity = row_identity(ckpt, manifests, auc=auc_splits, train_sequences=TRAIN_SEQUENCES)
        row, _ = json_cache(out / f"{ckpt.stem}.json", identity, f"curve row {ckpt.name}",
                            lambda c=ckpt: checkpoint_row(c, data, out, auc_splits))  # announces reuse itself
        rows.append(row)
    print(json.dumps({"host": host_stamp(), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
