"""``sbmvtrack test`` (the online tracker over a benchmark) and ``sbmvtrack eval`` (OPE scores of result
folders). The runner is :mod:`sbmvtrack.evaluation.runner`; the scores and reports :mod:`sbmvtrack.analysis`."""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sbmvtrack.analysis.scoring import UAV_TAG_DATASETS, convention_label, evaluate_results_dir
from sbmvtrack.data.datasets import build_benchmark
from sbmvtrack.data.datasets.base import DatasetChoiceError, Sequence, SequenceDataset, select_names
from sbmvtrack.evaluation.results import folder_labels, is_finished, result_stem
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.preflight import check_device, check_output_dir
from sbmvtrack.foundation.runtime import ThreadPolicy, resolve_auto_device


@dataclass(frozen=True)
class TestOptions:
    __test__ = False  # not a pytest test class, despite the name

    config: Path
    checkpoint: Path
    dataset: str
    root: Path
    output: Path | None = None  # default results/<dataset>/<config name>
    workers: int = 1
    overrides: list[str] = field(default_factory=list)  # --set KEY=VALUE
    int_boxes: bool = False  # int-truncated boxes (OSTrack family)
    result_names: str = "plain"  # or "pytracking"
    sequences: list[str] | None = None  # only these
    threads: int | None = None  # per worker with workers > 1 (default 1 each), else the cores
    device: str = "auto"
    backend: str = "eager"
    precision: str = "fp32"
    thread_policy: ThreadPolicy | None = None  # set by the command line's entry before torch loads


def _selected(dataset: SequenceDataset, wanted: list[str] | None, name: str) -> list[str]:
    names, unknown = select_names(dataset.sequence_names(), wanted)
    if unknown:
        raise DatasetChoiceError(f"{name}: no such sequence(s): {', '.join(sorted(set(unknown)))}")
    return names


def test(opts: TestOptions) -> int:
    """Track every selected sequence not finished yet; the device, output folder, checkpoint and every
    annotation are checked before the first frame, so a bad row fails now rather than hours later."""
    from sbmvtrack.evaluation.runner import begin_run, make_run_spec, run_benchmark, tracks_serially
    from sbmvtrack.models.checkpoint import CheckpointError, resolve_checkpoint  # torch

    device = resolve_auto_device(check_device(opts.device))
    cfg = load_config(opts.config, opts.overrides)
    out_dir = (opts.output or Path("results") / opts.dataset / cfg.name).resolve()
    check_output_dir(out_dir, "--output" if opts.output else "output folder")
    checkpoint = resolve_checkpoint(opts.checkpoint).resolve()
    if not checkpoint.is_file():  # before reading the benchmark; load_inference_model says the rest
        raise CheckpointError(f"checkpoint not found: {checkpoint}")
    dataset = build_benchmark(opts.dataset, opts.root)
    names = _selected(dataset, opts.sequences, opts.dataset)
    for name in names:
        if not is_finished(out_dir, result_stem(opts.dataset, name, opts.result_names)):
            dataset.get_sequence(name)
    spec = make_run_spec(cfg, checkpoint, opts.dataset, opts.root, out_dir, workers=opts.workers,
                         threads=opts.threads, int_boxes=opts.int_boxes, device=device,
                         result_names=opts.result_names, backend=opts.backend, precision=opts.precision)
    tracker = begin_run(spec, opts.thread_policy, serial=tracks_serially(opts.workers, len(names)))
    if spec.backend != "eager":
        print(f"note: backend {spec.backend} records no firing rates; `sbmvtrack energy` needs a run with "
              "--backend eager", file=sys.stderr)
    fps = run_benchmark(spec, names, opts.workers, tracker=tracker)
    mean_fps = f", mean {np.mean(list(fps.values())):.1f} fps" if fps else ""
    print(f"{len(fps)} sequences tracked, {len(names) - len(fps)} already finished{mean_fps}; results in {out_dir}")
    return 0


@dataclass(frozen=True)
class EvalOptions:
    results: list[Path]
    dataset: str
    root: Path
    json: bool = False
    plots: Path | None = None  # folder for the PNG plots
    attributes: bool = False  # per-attribute tables
    convention: str = "ostrack"  # invalid-GT convention: ostrack, exclude-invalid, pysot
    sequences: list[str] | None = None  # only these


def evaluate(opts: EvalOptions) -> int:
    """Score every result folder on the same sequences with the same convention."""
    from sbmvtrack.analysis.report import format_attribute_tables, format_table, to_json, write_plots  # matplotlib

    uav_tag = opts.dataset in UAV_TAG_DATASETS
    label = convention_label(opts.convention, uav_tag)
    dirs = [Path(p).resolve() for p in opts.results]
    if opts.plots:
        check_output_dir(opts.plots, "--plots")  # before the (long) scoring
    dataset = build_benchmark(opts.dataset, opts.root)
    sequences: list[Sequence] = [dataset.get_sequence(n) for n in _selected(dataset, opts.sequences, opts.dataset)]
    evals = [evaluate_results_dir(d, sequences, opts.convention, uav_tag, name)
             for d, name in zip(dirs, folder_labels(dirs), strict=True)]
    if opts.plots:
        written = write_plots(evals, sequences, opts.plots, opts.dataset, label, opts.attributes)
        print(f"wrote {len(written)} plots to {opts.plots}", file=sys.stderr)
    if opts.json:
        print(json.dumps(to_json(evals, sequences, opts.dataset, opts.convention, uav_tag, opts.attributes)))
        return 0
    print(format_table(evals, opts.dataset, label))
    if opts.attributes:
        print()
        print(format_attribute_tables(evals, sequences, label))
    return 0
