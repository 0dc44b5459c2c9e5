"""The experiment pipeline that ``sbmvtrack demo`` and ``sbmvtrack study`` share: the synthetic data,
training at a fixed thread count, tracking a split and scoring it, each output cached under an identity.

Every cache keeps its identity (:mod:`sbmvtrack.foundation.identity`: the resolved config with its seeds, the data
manifest's hash, the package version and, for tracking results, the checkpoint's hash) beside it:
``identity.json`` in a cached folder, ``<name>.identity.json`` beside a cached JSON file. A run reuses a
cache only when the identity it would write is equal; otherwise it rebuilds the cache and prints one line
naming the fields that differ. Each check is returned as a :class:`CacheCheck` for the caller's report.

- A *folder* cache (a training run, a results folder) gets its identity before it is built, so an
  interrupted build resumes under the same identity (training from its newest checkpoint, tracking
  from its finished sequences); a changed identity empties the folder first.
- A *file* cache (the synthetic data's manifest, a JSON result) gets its identity after it is written,
  so a file whose build was interrupted is never reused.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sbmvtrack.analysis.scoring import UAV_TAG_DATASETS, evaluate_results_dir
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.synthetic import MANIFEST, generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.evaluation.diagnostics import OneStepPairs, one_step_pairs
from sbmvtrack.evaluation.results import is_finished
from sbmvtrack.evaluation.runner import TrackingPool, begin_run, make_run_spec, run_benchmark, tracks_serially
from sbmvtrack.foundation.config.coerce import to_dict
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.fileio import exclusive_lock, write_text_atomic
from sbmvtrack.foundation.identity import (
    as_stored,
    file_sha256,
    identity_changes,
    package_version,
    read_identity,
    write_identity,
)
from sbmvtrack.foundation.runtime import threads_for
from sbmvtrack.foundation.timing import kernel_stamp
from sbmvtrack.training.trainer import train

# Training runs one torch thread (beside at most one loader worker): the same on every machine with
# >= 2 cores, so the weights are too (a reduction's order, hence its float result, can depend on the
# thread count).
TRAIN_THREADS = 1
IDENTITY = "identity.json"
# every 10th frame pair in the one-step figures (the demo's, release_curve.py's, one_step_breakdown.py's); the
# cached pairs are named by it, so the scripts that share them share it
ONE_STEP_STRIDE = 10
DATA_LOCK = ".identity.lock"  # held while a data folder is checked and made (synthetic_data)
FINAL_MODEL = "model_final.pt"
MANIFEST_NAMES = ("synthetic.json",)  # data manifests looked for in a data root and the folders above it
_SHOWN_CHANGES = 6


# ----------------------------------------------------------------------------------------------
# Reuse or rebuild
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CacheCheck:
    """What became of one cache: ``status`` is 'reused', 'resumed', 'new', or 'rebuilt: <why>'."""

    what: str
    path: str
    status: str

    @property
    def reused(self) -> bool:
        return self.status == "reused"

    def line(self) -> str:
        return f"{self.what}: {self.status} ({self.path})"


def _why_rebuilt(stored: dict | None, identity: dict, present: bool) -> str | None:
    """None when ``stored`` matches; else why the cache is rebuilt."""
    if not present:
        return "new"
    if stored is None:
        return "rebuilt: no stored identity"
    changed = identity_changes(stored, as_stored(identity))
    if not changed:
        return None
    more = f" and {len(changed) - _SHOWN_CHANGES} more" if len(changed) > _SHOWN_CHANGES else ""
    return f"rebuilt: {', '.join(changed[:_SHOWN_CHANGES])}{more} changed"


def announce(check: CacheCheck) -> CacheCheck:
    print(f"[cache] {check.line()}", file=sys.stderr, flush=True)
    return check


def folder_cache(folder: Path, identity: dict, what: str, finished: Callable[[Path], bool]) -> CacheCheck:
    """Keep ``folder`` when its stored identity equals ``identity`` ('reused' when ``finished(folder)``,
    else 'resumed'); otherwise empty it and store ``identity``, so it is built afresh under it."""
    folder = Path(folder)
    present = folder.is_dir() and any(folder.iterdir())
    why = _why_rebuilt(read_identity(folder / IDENTITY), identity, present)
    if why is None:
        return announce(CacheCheck(what, str(folder), "reused" if finished(folder) else "resumed"))
    if folder.exists():
        shutil.rmtree(folder)
    write_identity(folder / IDENTITY, identity)
    return announce(CacheCheck(what, str(folder), why))


def identity_path_of(path: Path) -> Path:
    """Where the identity of the cached file ``path`` is stored: ``<stem>.identity.json`` beside it."""
    return path.with_name(f"{path.stem}.identity.json")


def finite(value: Any) -> Any:
    """``value`` with every NaN / infinity replaced by None (JSON has no such number)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def json_text(value: Any) -> str:
    """Strict JSON of ``value`` (non-finite numbers as null), paths as strings."""
    return json.dumps(finite(value), indent=1, allow_nan=False, default=_json_default) + "\n"


def _json_default(obj: Any) -> Any:
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def json_cache(path: Path, identity: dict, what: str, build: Callable[[], dict]) -> tuple[dict, CacheCheck]:
    """The JSON file ``path`` when the identity stored beside it equals ``identity``, else ``build()``
    written there (then its identity). Returns the value as read back from the file."""
    path = Path(path)
    id_path = identity_path_of(path)
    why = _why_rebuilt(read_identity(id_path), identity, path.is_file())
    if why is None:
        return json.loads(path.read_text(encoding="utf-8")), announce(CacheCheck(what, str(path), "reused"))
    id_path.unlink(missing_ok=True)  # the file is not this identity's until both are written
    text = json_text(build())
    write_text_atomic(path, text)
    write_identity(id_path, identity)
    return json.loads(text), announce(CacheCheck(what, str(path), why))


def one_step_pairs_cached(ckpt: Path, root: Path, reader: str, out: Path, split: str, stride: int) -> OneStepPairs:
    """:func:`~sbmvtrack.evaluation.diagnostics.one_step_pairs` of checkpoint ``ckpt`` on dataset ``reader``
    at ``root`` (named ``split``), kept as ``out/<ckpt stem>.<split>_s<stride>.pairs.json`` under the weights',
    the data's and the kernels' identity: the analyses of the same pairs (release_curve.py --fit,
    one_step_breakdown.py) track them once."""
    from sbmvtrack.models.checkpoint import load_inference_model

    def build() -> dict:
        model, cfg = load_inference_model(ckpt)
        return one_step_pairs(model, cfg, list(build_dataset(reader, root)), stride=stride).to_dict()

    identity = {"checkpoint_sha256": file_sha256(ckpt), "data": data_manifest(root), "reader": reader,
                "stride": stride, "kernels": kernel_stamp()}
    path = Path(out) / f"{Path(ckpt).stem}.{split}_s{stride}.pairs.json"
    value, _ = json_cache(path, identity, f"{split} pairs {Path(ckpt).name}", build)
    return OneStepPairs.from_dict(value)


# ----------------------------------------------------------------------------------------------
# Identities
# ----------------------------------------------------------------------------------------------


def data_manifest(root: str | os.PathLike | None) -> str | None:
    """sha256 of the manifest of the data set holding ``root`` (in ``root`` or a folder above it, so a
    split folder finds its set's manifest); None when there is none."""
    if root is None:
        return None
    here = Path(root).resolve()
    for folder in (here, *list(here.parents)[:2]):
        for name in MANIFEST_NAMES:
            if (folder / name).is_file():
                return file_sha256(folder / name)
    return None


def training_identity(cfg: Config) -> dict:
    """What a training run's weights depend on: every config section but the tracker's, and the data."""
    tree = to_dict(cfg)
    tree.pop("tracker")  # inference settings: no training step reads them
    roots = [d["root"] for d in (*tree["data"]["datasets"], *tree["data"]["val_datasets"])]
    return {"version": package_version(), "config": tree, "data_manifests": [data_manifest(r) for r in roots],
            "kernels": kernel_stamp()}


def results_identity(cfg: Config, checkpoint: Path, root: Path, dataset: str) -> dict:
    """What a results folder depends on: the tracking config, the weights (by hash), the split and the
    CPU kernels (a tracked sequence differs between kernel levels)."""
    return {"version": package_version(), "config": to_dict(cfg), "checkpoint_sha256": file_sha256(checkpoint),
            "dataset": dataset, "data_manifest": data_manifest(root), "split": Path(root).name,
            "kernels": kernel_stamp()}


# ----------------------------------------------------------------------------------------------
# The pipeline
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticData:
    """A generated benchmark: its plan (sequence counts and lengths, seed) and its generator ('synthetic',
    or 'photo' for the real-photo benchmark of :mod:`sbmvtrack.data.photo`)."""

    plan: BenchmarkPlan
    generator: str = "synthetic"


@dataclass(frozen=True)
class DemoSettings:
    """The recipe the demo and the study share: the benchmarks' sizes, the OpenCV references, the tracking
    workers and the overrides of a smoke run."""

    photo: SyntheticData
    synthetic: SyntheticData
    opencv: tuple[str, ...]
    workers: int  # tracking processes
    overrides: tuple[str, ...]

    def split(self, benchmark: str) -> SyntheticData:
        return getattr(self, benchmark)

    def plan(self, benchmark: str) -> BenchmarkPlan:
        return self.split(benchmark).plan


# The training budget is the demo config's schedule (epochs x pairs_per_epoch / batch optimizer steps), a
# count, never a wall-clock time (benchmarks/bench_demo.py prints the phase times). The synthetic test split
# is the one the demo always reported (8 x 250 frames, seed 0).
FULL = DemoSettings(photo=SyntheticData(BenchmarkPlan(n_train=200, n_val=16, n_test=8, train_frames=50,
                                                     test_frames=250, val_frames=150), "photo"),
                    synthetic=SyntheticData(BenchmarkPlan(n_train=200, n_val=8, n_test=8, train_frames=50,
                                                          test_frames=250)),
                    opencv=("csrt", "kcf", "mil"), workers=2, overrides=())
SMOKE = DemoSettings(photo=SyntheticData(BenchmarkPlan(n_train=3, n_val=2, n_test=2, train_frames=12, test_frames=16),
                                         "photo"),
                     synthetic=SyntheticData(BenchmarkPlan(n_train=3, n_val=1, n_test=2, train_frames=12,
                                                           test_frames=16)),
                     opencv=("kcf",), workers=1,
                     overrides=("train.max_steps=2", "train.batch_size=4", "data.pairs_per_epoch=8",
                                "data.num_workers=0", "data.max_gap=8", "train.log_every=1"))
# Larger validation splits of the demo's generators and seed, for the choices (a checkpoint, an inference
# setting) that the demo's 16 photo and 8 synthetic validation sequences are too few to make. A sequence
# is drawn from (seed, split, index) alone, so these begin with the demo's validation sequences (FULL;
# tests/data/test_synthetic.py); lengths as there.
LARGE_VAL = {"photo": SyntheticData(BenchmarkPlan(n_train=0, n_test=0, n_val=64, val_frames=150), "photo"),
             "synthetic": SyntheticData(BenchmarkPlan(n_train=0, n_test=0, n_val=32, val_frames=250))}
# A second, larger draw never used for a choice before (seed 1: spawn keys [1, stream, index], disjoint from
# every split of seed 0), for a choice that LARGE_VAL, read many times over, can no longer make afresh.
FRESH_VAL = {"photo": SyntheticData(BenchmarkPlan(n_train=0, n_test=0, n_val=128, val_frames=150, seed=1), "photo"),
             "synthetic": SyntheticData(BenchmarkPlan(n_train=0, n_test=0, n_val=64, val_frames=250, seed=1))}
# A third draw (seed 2) of LARGE_VAL's sizes, to confirm on new sequences a choice made on FRESH_VAL.
CONFIRM_VAL = {"photo": SyntheticData(BenchmarkPlan(n_train=0, n_test=0, n_val=64, val_frames=150, seed=2), "photo"),
               "synthetic": SyntheticData(BenchmarkPlan(n_train=0, n_test=0, n_val=32, val_frames=250, seed=2))}
# A fourth draw (seed 3), the same sizes, for the seventeenth session's choice (FRESH_VAL and CONFIRM_VAL had
# been read for one).
THIRD_VAL = {"photo": SyntheticData(BenchmarkPlan(n_train=0, n_test=0, n_val=64, val_frames=150, seed=3), "photo"),
             "synthetic": SyntheticData(BenchmarkPlan(n_train=0, n_test=0, n_val=32, val_frames=250, seed=3))}
VALIDATION_SETS = {"large": LARGE_VAL, "fresh": FRESH_VAL, "confirm": CONFIRM_VAL, "third": THIRD_VAL}


def _generate(out: Path, spec: SyntheticData, workers: int | None) -> None:
    if spec.generator == "photo":
        from sbmvtrack.data.photo import PHOTO as kind
    else:
        from sbmvtrack.data.synthetic.writer import SYNTHETIC as kind
    generate_synthetic(out, spec.plan, kind, workers)


def synthetic_data(out: Path, spec: SyntheticData, workers: int | None = None) -> tuple[Path, CacheCheck]:
    """The benchmark ``spec`` under ``out``, reused when it was generated with the same ``spec``."""
    out = Path(out)
    identity = {"version": package_version(), **dataclasses.asdict(spec)}
    id_path = out / IDENTITY
    # Two processes asking for one folder at once: the second waits here, then finds it made and reuses it.
    with exclusive_lock(out / DATA_LOCK):
        why = _why_rebuilt(read_identity(id_path), identity, (out / MANIFEST).is_file())
        if why is None:
            return out, announce(CacheCheck(f"{spec.generator} data", str(out), "reused"))
        id_path.unlink(missing_ok=True)
        _generate(out, spec, workers)
        write_identity(id_path, identity)
    return out, announce(CacheCheck(f"{spec.generator} data", str(out), why))


def large_val_roots(data_dir: Path, specs: dict[str, SyntheticData] = LARGE_VAL) -> dict[str, Path]:
    """Each benchmark's folder of ``specs`` (one of VALIDATION_SETS) under ``data_dir`` (its validation split
    in ``val/``), made if missing and reused when the same."""
    return {bench: synthetic_data(Path(data_dir) / bench, spec)[0] for bench, spec in specs.items()}


def validation_set_roots(name: str, data_dir: Path | None = None) -> dict[str, Path]:
    """:func:`large_val_roots` of the validation set ``name`` (a key of VALIDATION_SETS), under ``data_dir`` or
    by default ``runs/release_eval/<name>_val``."""
    return large_val_roots(data_dir or Path(f"runs/release_eval/{name}_val"), VALIDATION_SETS[name])


@dataclass(frozen=True)
class Trained:
    checkpoint: Path  # the final weights
    summary: dict  # the trainer's summary.json
    check: CacheCheck


def train_model(cfg: Config, run_dir: Path) -> Trained:
    """``cfg`` trained into ``run_dir`` at TRAIN_THREADS threads, or the finished run there of the same
    identity (an unfinished one resumes from its newest checkpoint)."""

    run_dir = Path(run_dir)
    check = folder_cache(run_dir, training_identity(cfg), "training", lambda d: (d / FINAL_MODEL).is_file())
    if check.reused:
        summary_path = run_dir / "summary.json"
        summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    else:
        with threads_for(TRAIN_THREADS):
            summary = train(cfg, run_dir, resume=True)
    return Trained(run_dir / FINAL_MODEL, summary, check)


@dataclass(frozen=True)
class SplitRun:
    fps: dict[str, float]  # sequence -> FPS of the sequences tracked now
    identity: dict  # the results folder's identity
    check: CacheCheck


def run_split(cfg: Config, checkpoint: Path, root: Path, out_dir: Path, workers: int = 1,
              dataset: str = "synthetic", device: str = "cpu", pool: TrackingPool | None = None) -> SplitRun:
    """The online tracker of ``cfg`` with ``checkpoint`` over every sequence of the split ``root`` into
    ``out_dir`` (one torch thread per process); finished sequences of the same identity are kept. ``pool``:
    the workers of :func:`~sbmvtrack.evaluation.runner.tracking_pool`, shared by several runs."""

    checkpoint, root, out_dir = Path(checkpoint).resolve(), Path(root).resolve(), Path(out_dir).resolve()
    names = build_dataset(dataset, root).sequence_names()
    spec = make_run_spec(cfg, checkpoint, dataset, root, out_dir, threads=1, device=device)
    identity = results_identity(cfg, checkpoint, root, dataset)
    check = folder_cache(out_dir, identity, "results", lambda d: all(is_finished(d, spec.stem(n)) for n in names))
    if check.reused:  # every sequence finished under this identity: no model to load
        return SplitRun({}, identity, check)
    tracker = begin_run(spec, serial=tracks_serially(workers, len(names), pool))
    return SplitRun(run_benchmark(spec, names, workers=workers, pool=pool, tracker=tracker), identity, check)


def tracked_and_scored(cfg: Config, checkpoint: Path, root: Path, out_dir: Path, dataset: str = "synthetic",
                       pool: TrackingPool | None = None) -> tuple:
    """:func:`run_split` then :func:`score`: the split's TrackerEvaluation (summary and per sequence) and
    whether its results were reused (the CacheCheck)."""
    check = run_split(cfg, checkpoint, root, out_dir, dataset=dataset, pool=pool).check
    (ev,), _ = score({Path(out_dir).name: Path(out_dir)}, root, dataset)
    return ev, check


def split_evaluation(cfg: Config, checkpoint: Path, root: Path, out_dir: Path, dataset: str = "synthetic"):
    """The split's TrackerEvaluation (:func:`tracked_and_scored`)."""
    return tracked_and_scored(cfg, checkpoint, root, out_dir, dataset)[0]


def split_success_auc(cfg: Config, checkpoint: Path, root: Path, out_dir: Path, dataset: str = "synthetic") -> float:
    """The split's success AUC in percent (:func:`split_evaluation`)."""
    return 100.0 * split_evaluation(cfg, checkpoint, root, out_dir, dataset).summary.success_auc


def score(result_dirs: dict[str, Path], root: Path, dataset: str = "synthetic",
          convention: str = "ostrack") -> tuple[list, list]:
    """(one TrackerEvaluation per named results folder, the split's sequences) on the split ``root``."""

    sequences = list(build_dataset(dataset, root))
    uav_tag = dataset in UAV_TAG_DATASETS
    return [evaluate_results_dir(d, sequences, convention, uav_tag, name) for name, d in result_dirs.items()], sequences
