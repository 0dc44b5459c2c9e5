"""``sbmvtrack data verify | synth | photo``: check a dataset's layout, write the generated benchmarks."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from sbmvtrack.data.boxtext import AnnotationError
from sbmvtrack.data.datasets import BENCHMARK_NAMES, build_dataset
from sbmvtrack.data.datasets.base import DatasetLayoutError
from sbmvtrack.data.photo import PHOTO
from sbmvtrack.data.synthetic.writer import (
    DEFAULT_TEST,
    DEFAULT_TEST_FRAMES,
    DEFAULT_TRAIN,
    SYNTHETIC,
    BenchmarkPlan,
    Generator,
    generate_synthetic,
)
from sbmvtrack.data.verify import format_report, verify_dataset
from sbmvtrack.foundation.preflight import check_output_dir


@dataclass(frozen=True)
class VerifyOptions:
    name: str
    root: Path
    split: str | None = None
    json: bool = False
    quick: bool = False  # only the first and last frame of each video


def verify(opts: VerifyOptions) -> int:
    """Exit status 0 when clean, 1 when files are missing or annotations malformed, 2 without the layout."""
    try:
        ds = build_dataset(opts.name, opts.root, split=opts.split)
    except (DatasetLayoutError, AnnotationError) as err:
        if not opts.json:
            raise
        # --json promises one JSON object on stdout, even for a root without the layout
        print(json.dumps({"dataset": opts.name, "root": str(opts.root), "ok": False, "layout_error": str(err)}))
        return 2
    report = verify_dataset(ds, opts.name.lower() in BENCHMARK_NAMES, opts.quick)
    print(json.dumps(report, indent=1) if opts.json else format_report(report))
    return 0 if report["ok"] else 1


@dataclass(frozen=True)
class GenerateOptions:
    out: Path
    train: int | None = None  # training sequences (default: the generator's)
    test: int | None = None  # test sequences (default: the generator's)
    seed: int = 0
    frames: int | None = None  # frames per test sequence


def synth(opts: GenerateOptions) -> int:
    """The synthetic UAV benchmark under ``opts.out``."""
    return _generate(opts, SYNTHETIC)


def photo(opts: GenerateOptions) -> int:
    """The photo benchmark (real photographs; the ``photos`` extra) under ``opts.out``."""
    return _generate(opts, PHOTO)


def _generate(opts: GenerateOptions, kind: Generator) -> int:
    n_train = DEFAULT_TRAIN if opts.train is None else opts.train
    n_test = DEFAULT_TEST if opts.test is None else opts.test
    check_output_dir(opts.out, "OUT")
    plan = BenchmarkPlan(n_train, n_test, opts.seed, opts.frames or DEFAULT_TEST_FRAMES)
    manifest = generate_synthetic(opts.out, plan, kind)
    print(f"wrote {n_train} training sequences ({manifest['train']['frames']} frames, GOT-10k layout) to "
          f"{opts.out / 'train'} and {n_test} test sequences ({manifest['test']['frames']} frames, "
          f"UAV123 layout, dataset 'synthetic') to {opts.out / 'test'} in {manifest['seconds']} s")
    return 0
