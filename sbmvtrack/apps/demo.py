"""`sbmvtrack demo`: the whole system on the embedded default data, on a CPU, in a few minutes.

1. generate two benchmarks, each with train / validation / test splits from random streams of their own:
   the **photo** benchmark (real photographs, held out by source photo: a test photo is never seen in
   training or validation, :mod:`sbmvtrack.data.photo`) and the **synthetic** one (its test split keeps
   the generator settings it always had, :mod:`sbmvtrack.data.synthetic`);
2. only with ``--from-scratch`` (``make demo-scratch``): train ``configs/demo.yaml`` (the tiny config on
   half photo, half synthetic pairs) for a fixed number of optimizer steps, so the same seed gives the same
   weights on a busy machine as on a quiet one, and choose its scale damping (``tracker.size_update_rate``)
   on the two **validation** splits;
3. run the shipped tracker (``sbmvtrack_release``, the weights of sbmvtrack/models/pretrained.py, at the
   paper's inference: size rate 1.0) on both **test** splits, and with ``--from-scratch`` the tiny network
   with its chosen setting and with the paper's, beside OpenCV's CSRT, KCF and MIL and a "box stays where it
   started" baseline, and score all of them with the same OPE code (``ostrack`` convention);
4. write a report folder under ``OUTPUT/report``: ``metrics.json`` (one block per test split, each with the
   host stamp of :func:`sbmvtrack.foundation.timing.host_stamp`, as ``demo.json`` has), plots and
   energy report per split, the size and aspect bias and one-step check of the lead spiking tracker (the
   from-scratch one when trained), the validation sweep, an annotated video of a photo test sequence and
   ``summary.md``.

The demo writes only under its output folder. ``--readme README.md`` (the maintainers' ``make readme-demo``)
also publishes the measured summary into the README's demo section.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2

from sbmvtrack.analysis.energy_analysis import add_accuracy, analyze_run
from sbmvtrack.analysis.energy_text import format_report, report_json
from sbmvtrack.analysis.metrics import paired_difference
from sbmvtrack.analysis.plots import write_energy_plots
from sbmvtrack.analysis.report import to_json, write_plots
from sbmvtrack.apps.experiments import (
    ONE_STEP_STRIDE,
    CacheCheck,
    DemoSettings,
    Trained,
    data_manifest,
    folder_cache,
    json_text,
    run_split,
    score,
    synthetic_data,
    tracked_and_scored,
    train_model,
)
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.energy.formula import FORMULA
from sbmvtrack.evaluation.baselines import opencv_name, results_fps, run_opencv, write_static_baseline
from sbmvtrack.evaluation.diagnostics import bias_on_gt_crops, bias_on_training_pairs, one_step_tracking
from sbmvtrack.evaluation.runner import TrackingPool, tracking_pool
from sbmvtrack.foundation.config.loading import derive, load_config, save_config
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.fileio import write_text_atomic
from sbmvtrack.foundation.identity import package_version
from sbmvtrack.foundation.timing import host_stamp
from sbmvtrack.models.checkpoint import checkpoint_config, load_inference_model
from sbmvtrack.tracking.api import Tracker
from sbmvtrack.tracking.sources import open_source
from sbmvtrack.tracking.video import TrackOutputs, track_to_outputs

TINY = "sbmvtrack_tiny"
PAPER_INFERENCE = "sbmvtrack_tiny_paper_inference"  # the same weights, size_update_rate 1.0 (OSTrack, the paper)
RELEASE = "sbmvtrack_release"  # the shipped weights (sbmvtrack/models/pretrained.py), at the paper's inference
STATIC = "static_baseline"
SIZE_RATES = (1.0, 0.5, 0.25)  # candidates of tracker.size_update_rate, compared on validation
BAR_TRACKER = "opencv_csrt"  # the tiny spiking tracker must beat this one's success AUC on each test split
BENCHMARKS = ("photo", "synthetic")  # data/<benchmark>/{train,val,test}
README_START, README_END = "<!-- demo-summary:start -->", "<!-- demo-summary:end -->"


def default_config_path() -> Path:
    here = Path("configs/demo.yaml")
    return here if here.is_file() else Path(__file__).resolve().parent.parent / "configs" / "demo.yaml"


def _step(msg: str) -> float:
    print(f"[demo] {msg}", file=sys.stderr, flush=True)
    return time.perf_counter()


def make_data(data_dir: Path, settings: DemoSettings) -> tuple[dict[str, Path], list[CacheCheck]]:
    """Both benchmarks under ``data_dir/<benchmark>``, each reused when generated with the same settings."""
    made = {b: synthetic_data(data_dir / b, settings.split(b)) for b in BENCHMARKS}
    return {b: root for b, (root, _) in made.items()}, [check for _, check in made.values()]


def _benchmark_roots(cfg: Config, data: dict[str, Path]) -> dict[str, str]:
    """``data.datasets.<i>.root`` -> the demo's folder, for each dataset whose root is named after one of the
    benchmarks: its training split (``data/photo`` in configs/demo.yaml, ``runs/release_data/photo`` in the
    shipped weights' config; `make release-photo-data` writes the demo's photo split there)."""
    return {f"data.datasets.{i}.root": str(data[Path(d.root).name])
            for i, d in enumerate(cfg.data.datasets) if Path(d.root).name in data}


def on_demo_data(cfg: Config, data: dict[str, Path]) -> Config:
    """``cfg`` with its benchmark datasets read from the demo's data (:func:`_benchmark_roots`)."""
    return derive(cfg, _benchmark_roots(cfg, data))


def training_config(cfg_path: Path, data: dict[str, Path], s: DemoSettings) -> Config:
    """The config trained on the demo's data for its full schedule (no wall-clock limit). Its datasets are
    the benchmarks' training splits in the config's order (``data/photo``, ``data/synthetic`` roots)."""
    base = load_config(cfg_path)
    roots = _benchmark_roots(base, data)
    for i, d in enumerate(base.data.datasets):
        if f"data.datasets.{i}.root" not in roots:
            raise ValueError(f"{cfg_path}: data.datasets.{i}.root '{d.root}' is none of the demo's benchmarks "
                             f"({', '.join(BENCHMARKS)})")
    return load_config(cfg_path, [*(f"{k}={v}" for k, v in roots.items()), "train.max_minutes=null", *s.overrides])


def with_size_rate(cfg: Config, rate: float) -> Config:
    return derive(cfg, {"tracker.size_update_rate": rate})


def choose_size_rate(cfg: Config, checkpoint: Path, val_roots: dict[str, Path], out: Path,
                     pool: TrackingPool | None, checks: list[CacheCheck]) -> tuple[float, dict]:
    """The candidate of SIZE_RATES with the best mean validation success AUC over the benchmarks (each
    benchmark counts once; ties go to the larger rate). Returns it and the sweep, rate -> split -> AUC."""
    sweep: dict[float, dict[str, float]] = {}
    for rate in SIZE_RATES:
        sweep[rate] = {}
        for bench, root in val_roots.items():
            ev, check = tracked_and_scored(with_size_rate(cfg, rate), checkpoint, root,
                                           out / bench / f"size_rate_{rate:g}", pool=pool)
            checks.append(check)
            sweep[rate][f"{bench}_val"] = 100.0 * ev.summary.success_auc
        sweep[rate]["mean"] = sum(sweep[rate].values()) / len(val_roots)
    best = max(SIZE_RATES, key=lambda r: (round(sweep[r]["mean"], 6), r))
    return best, sweep


def _opencv_done(folder: Path, name: str) -> bool:
    return (folder / f"{name}.txt").is_file() and (folder / f"{name}_time.txt").is_file()


def run_opencv_trackers(trackers: tuple[str, ...], roots: dict[str, Path], out: Path,
                        workers: int) -> tuple[dict[str, dict[str, float]], list[CacheCheck]]:
    """Every OpenCV tracker on every split (split -> tracker -> FPS), each results folder kept only under
    the same identity (tracker, split, data manifest, OpenCV and package versions)."""


    fps: dict[str, dict[str, float]] = {}
    checks = []
    for split, root in roots.items():
        sequences = list(build_dataset("synthetic", root))
        fps[split] = {}
        for t in trackers:
            folder = out / split / opencv_name(t)
            identity = {"version": package_version(), "tracker": t, "opencv": cv2.__version__,
                        "data_manifest": data_manifest(root), "split": Path(root).name}
            check = folder_cache(folder, identity, f"{opencv_name(t)} results",
                                 lambda d, seqs=sequences: all(_opencv_done(d, s.name) for s in seqs))
            checks.append(check)
            fps[split][opencv_name(t)] = run_opencv(t, sequences, folder, workers)
    return fps, checks


def evaluate(result_dirs: dict[str, Path], test_root: Path, report: Path, label: str, host: dict) -> dict:
    """One metrics.json block: the OPE scores of every results folder, and the ``host`` (timing.host_stamp)."""
    evals, sequences = score(result_dirs, test_root)
    report.mkdir(parents=True, exist_ok=True)
    write_plots(evals, sequences, report, label, "ostrack", attributes=False)
    return {**to_json(evals, sequences, label, "ostrack", False, attributes=True), "host": host}


def energy(results: Path, names: list[str], test_root: Path, report: Path) -> dict[str, dict]:
    """The energy report of the spiking trackers ``names`` (result folders under ``results``) on one split:
    one file set, one entry per tracker."""
    runs = [analyze_run(results / name, name) for name in names]
    for run in runs:
        add_accuracy(run, "synthetic", str(test_root))
    blob = report_json(runs)
    write_text_atomic(report / "energy.json", json.dumps(blob, indent=1) + "\n")
    write_text_atomic(report / "energy.txt", format_report(runs) + "\n")
    write_energy_plots(runs, report)
    return {run.name: blob["datasets"][run.dataset]["runs"][run.name] for run in runs}


def one_step_diagnostics(cfg: Config, checkpoint: Path, test_roots: dict[str, Path]) -> tuple[dict, dict]:
    """Size and aspect bias (on training pairs and on each test split's ground-truth-centred crops) and the
    one-step tracking check of each test split (search around the previous frame's ground truth)."""
    model, cfg = load_inference_model(checkpoint, cfg)
    bias = {"training_pairs": bias_on_training_pairs(model, cfg).to_dict()}
    steps = {}
    for split, root in test_roots.items():
        sequences = list(build_dataset("synthetic", root))
        bias[f"gt_crops_{split}"] = bias_on_gt_crops(model, cfg, sequences).to_dict()
        steps[split] = one_step_tracking(model, cfg, sequences, stride=ONE_STEP_STRIDE).to_dict()
    return bias, steps


def annotated_video(config: Path, checkpoint: Path, test_root: Path, report: Path) -> Path:
    """The first test sequence tracked as ``sbmvtrack track`` tracks a frame folder, into an annotated mp4."""
    seq = build_dataset("synthetic", test_root)[0]
    out = report / f"{seq.name}_tracked.mp4"
    tracker = Tracker.from_checkpoint(checkpoint, config=load_config(config), record_rates=True)
    source = open_source(str(Path(seq.frames[0]).parent), "auto", "auto")
    track_to_outputs(tracker, source, seq.boxes[0], source.first_size(),
                     TrackOutputs(out, report / f"{seq.name}_tracked.txt"))
    return out


def _row(name: str, m: dict, extra: str) -> str:
    return f"| {name} | {m['success_auc']:.1f} | {m['precision']:.1f} | {m['norm_precision']:.1f} | {extra} |"


SPLIT_TITLES = {
    "photo_test": "Photo benchmark (real photographs; test photos never seen in training or validation), "
                  "held-out **test** split",
    "synthetic_test": "Synthetic UAV benchmark, held-out **test** split (the generator settings it always had)",
}


@dataclass(frozen=True)
class DemoReport:
    """What the demo measured beside its metrics (``report/demo.json``, in this field order)."""

    checkpoint: str  # the weights the diagnostics ran on: the from-scratch model's, else the shipped ones
    times_reused: bool  # the phase times are those of the earlier run whose model this one reused
    seed: int  # train.seed of the weights above
    host: dict  # sbmvtrack.foundation.timing.host_stamp: CPU, ISA, versions, seed
    size_rate: float  # tracker.size_update_rate: chosen on validation (from scratch), else the paper's 1.0
    val_sweep: dict  # rate -> {benchmark: validation success AUC} ({} without the from-scratch model)
    size_bias: dict  # where -> mean log(pred/GT) of w / h / aspect, and the IoU
    one_step: dict  # split -> one-step IoU and centre hits, against the box that stays put
    train: dict  # the trainer's summary ({} without the from-scratch model)
    seconds: dict  # phase -> seconds
    n_val: str  # the validation sequences, in words
    reuse: dict  # output path -> "reused" or why it was rebuilt
    frames: dict  # test split -> frames per sequence
    batch: int | None  # of the from-scratch training (None without it)
    precision: str
    e_mac_pj: float
    e_ac_pj: float
    release: dict  # the shipped weights: name, file, sha256, the step they were trained to
    from_scratch: bool  # the tiny network was trained here (`sbmvtrack demo --from-scratch`)


def _energy_cells(run: dict, fps: float) -> str:
    return f"{run['energy_mj']:.4f} | {run['dense_ann_mj']:.4f} | {run['avg_sfr']:.3f} | {fps:.1f}"


def split_table(split: str, block: dict, energy_runs: dict, fps: dict[str, float], info: DemoReport) -> list[str]:
    """One test split's table: the shipped tracker, the from-scratch rows when trained, the references."""
    t = block["trackers"]
    lines = [
        f"{SPLIT_TITLES[split]} ({block['sequences']} sequences x {info.frames[split]} frames), OPE, "
        f"convention `{block['convention']}`:",
        "",
        "| tracker | success AUC | precision@20 | norm. precision | mJ/frame | dense ANN mJ | Avg SFR "
        "| FPS (CPU, 1 thread) |",
        "|---|---|---|---|---|---|---|---|",
        _row(f"{RELEASE} (the shipped weights; size_update_rate 1.0, paper inference)",
             t[RELEASE], _energy_cells(energy_runs[RELEASE], fps[RELEASE])),
    ]
    if info.from_scratch:
        lines += [
            _row(f"{TINY} (trained here from scratch, seed {info.seed}; size_update_rate {info.size_rate:g}, "
                 "chosen on validation)", t[TINY], _energy_cells(energy_runs[TINY], fps[TINY])),
            _row("same weights, size_update_rate 1.0 (paper inference)", t[PAPER_INFERENCE], "- | - | - | -"),
        ]
    for name in sorted(k for k in t if k.startswith("opencv_")):
        lines.append(_row(f"OpenCV {name.removeprefix('opencv_').upper()}", t[name], f"- | - | - | {fps[name]:.1f}"))
    lines.append(_row("static baseline (initial box)", t[STATIC], "- | - | - | -"))
    lines += ["", "Bar (above OpenCV CSRT): " + "; ".join(
        f"{name} {bar_text(t, name)}" for name in ([RELEASE, TINY] if info.from_scratch else [RELEASE])) + ".", ""]
    return lines


def bar_text(trackers: dict, name: str) -> str:
    """'met (+0.8 AUC; paired per-sequence s.e. 2.1, 8 sequences)': the tracker's success AUC above the
    bar tracker's, with the s.e. that says how clear the gap is on this many sequences."""
    bar = trackers.get(BAR_TRACKER)
    if not bar:
        return f"NOT met (no {BAR_TRACKER} result)"
    gap = trackers[name]["success_auc"] - bar["success_auc"]
    mine, theirs = ({n: s["success_auc"] for n, s in t["sequences"].items()} for t in (trackers[name], bar))
    _, se = paired_difference(mine, theirs)
    verdict = "met" if gap > 0 else "NOT met"
    return f"{verdict} ({gap:+.1f} AUC; paired per-sequence s.e. {se:.1f}, {len(mine)} sequences)"


def _bias_text(b: dict) -> str:
    return f"{b['log_w']:+.3f} / {b['log_h']:+.3f} / {b['log_aspect']:+.3f} (IoU {b['iou']:.2f})"


def summary_table(metrics: dict, energy_runs: dict, fps: dict[str, dict[str, float]], info: DemoReport) -> str:
    lead = TINY if info.from_scratch else RELEASE
    seeds = (f"One training seed (train.seed {info.seed}); the three-seed mean and s.d. are printed by "
             "`benchmarks/bench_demo_seeds.py` (README)." if info.from_scratch else
             f"The shipped weights ({info.release['file']}, sha256 {info.release['sha256'][:12]}..., "
             f"{info.release['trained']}); the from-scratch model is `make demo-scratch`.")
    lines = [seeds, ""]
    for split, block in metrics.items():
        lines += split_table(split, block, energy_runs[split], fps[split], info)
    if info.from_scratch:
        rows = ", ".join(f"{r:g}: " + " / ".join(f"{v:.1f}" for v in a.values()) for r, a in info.val_sweep.items())
        cols = " / ".join(next(iter(info.val_sweep.values())))
        lines.append(f"Validation sweep of tracker.size_update_rate (success AUC, {cols}; {info.n_val}): {rows}; "
                     f"chosen {info.size_rate:g}.")
    lines += [
        f"Diagnostics of {lead}. Size bias, mean log(pred/GT) of w / h / aspect w:h: "
        + "; ".join(f"{k.replace('_', ' ')} {_bias_text(v)}" for k, v in info.size_bias.items()) + ".",
        "One step from the ground truth (each search centred on the previous frame's true box; mean IoU / "
        "share of centres within half a box), tracker against the box staying where it was: "
        + "; ".join(f"{k.replace('_', ' ')} {v['iou']:.2f} / {100 * v['centre_hits']:.0f} % against "
                    f"{v['stay_iou']:.2f} / {100 * v['stay_centre_hits']:.0f} %" for k, v in info.one_step.items())
        + ".",
        _times_text(info),
        f"Firing rates on the normalized 0..1 scale; energy {FORMULA} (E_MAC {info.e_mac_pj} pJ, "
        f"E_AC {info.e_ac_pj} pJ).",
    ]
    return "\n".join(lines)


def _times_text(info: DemoReport) -> str:
    s = info.seconds
    phases = f"data {s['data']:.0f} s, test {s['test']:.0f} s, OpenCV beyond the rest {s['opencv']:.0f} s"
    if info.from_scratch:
        phases = (f"training {info.train.get('steps', '?')} steps (fixed), batch {info.batch}, {info.precision}, "
                  f"{s['train']:.0f} s; validation {s['val']:.0f} s; {phases}")
    reused = "; times of the earlier run whose outputs this one reused." if info.times_reused else "."
    return f"Whole demo {s['total']:.0f} s ({phases}){reused}"


def publish_readme(readme: Path, summary: str, plot: Path) -> None:
    text = readme.read_text(encoding="utf-8")
    if README_START not in text or README_END not in text:
        raise ValueError(f"{readme}: no '{README_START}' ... '{README_END}' section to rewrite")
    assets = readme.parent / "docs" / "demo"
    assets.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(plot, assets / plot.name)
    body = (f"{README_START}\n### Demo result (published by `make readme-demo`)\n\n{summary}\n\n"
            f"![success plot]({(assets / plot.name).relative_to(readme.parent).as_posix()})\n{README_END}")
    head, rest = text.split(README_START, 1)
    write_text_atomic(readme, head + body + rest.split(README_END, 1)[1])


def earlier_seconds(report: Path, checkpoint: Path) -> dict[str, float]:
    """Phase times of the earlier run whose outputs this run reuses (its trained model), else nothing."""
    path = report / "demo.json"
    if not (path.is_file() and checkpoint.is_file()):
        return {}
    earlier = json.loads(path.read_text())
    return earlier.get("seconds", {}) if earlier.get("checkpoint") == str(checkpoint) else {}


def _test_split(cfg: Config, chosen: Config, checkpoint: Path, root: Path, results: Path,
                pool: TrackingPool | None) -> list[CacheCheck]:
    """The chosen and the paper-inference rows of the spiking tracker on one test split."""
    checks = [run_split(chosen, checkpoint, root, results / TINY, pool=pool).check]
    paper = with_size_rate(cfg, 1.0)
    if chosen.tracker.size_update_rate == 1.0:  # the chosen setting is the paper's: one run serves both rows
        if (results / PAPER_INFERENCE).exists():
            shutil.rmtree(results / PAPER_INFERENCE)
        shutil.copytree(results / TINY, results / PAPER_INFERENCE)
    else:
        checks.append(run_split(paper, checkpoint, root, results / PAPER_INFERENCE, pool=pool).check)
    return checks


def shipped_tracker() -> tuple[Path, Config, dict]:
    """The shipped weights (their pinned sha256 checked), their own config at the paper's inference (size
    rate 1.0: nothing of them is chosen here), and what the report says of them."""
    from sbmvtrack.models.pretrained import DEFAULT_TRACKER, SHIPPED, pretrained_path

    path = pretrained_path(DEFAULT_TRACKER)
    cfg = checkpoint_config(path)  # no network built
    pin = SHIPPED[DEFAULT_TRACKER]
    return path, with_size_rate(cfg, 1.0), {"name": DEFAULT_TRACKER, "file": path.name, "sha256": pin.sha256,
                                            "trained": pin.trained}


def _train_from_scratch(cfg: Config, output: Path, report: Path, data: dict[str, Path], pool,
                        checks: list[CacheCheck], seconds: dict[str, float]) -> tuple[Config, Trained, dict]:
    """The tiny network trained here in its fixed steps, and its size rate chosen on validation."""
    t = _step(f"training {cfg.name} ({cfg.train.epochs} epochs x {cfg.data.pairs_per_epoch} pairs) -> "
              f"{output / 'train'}")
    trained = train_model(cfg, output / "train")
    checks.append(trained.check)
    seconds["train"] = time.perf_counter() - t
    t = _step(f"choosing tracker.size_update_rate among {SIZE_RATES} on the validation splits")
    rate, sweep = choose_size_rate(cfg, trained.checkpoint, {b: data[b] / "val" for b in BENCHMARKS}, output / "val",
                                   pool, checks)
    chosen = with_size_rate(cfg, rate)
    save_config(chosen, report / "chosen_config.yaml")
    seconds["val"] = time.perf_counter() - t
    return chosen, trained, sweep


def run_demo(output: Path, settings: DemoSettings, config: Path, readme: Path | None = None,
             data_dir: Path | None = None, from_scratch: bool = False) -> dict:
    """The demo into ``output`` (data under ``data_dir``, default ``output/data``): the shipped tracker on the
    test splits beside the OpenCV trackers and the static box; ``from_scratch`` also trains the tiny network
    in its fixed steps (configs/demo.yaml), chooses its size rate on validation and adds its rows."""
    start = time.perf_counter()
    seconds: dict[str, float] = {}
    report = output / "report"
    report.mkdir(parents=True, exist_ok=True)
    data_dir = data_dir or output / "data"
    _step(f"photo and synthetic benchmarks (train / val / test) -> {data_dir}")
    t = time.perf_counter()
    data, checks = make_data(data_dir, settings)
    tests = {f"{b}_test": data[b] / "test" for b in BENCHMARKS}
    seconds["data"] = time.perf_counter() - t
    release_ckpt, release_cfg, release = shipped_tracker()
    # The OpenCV trackers need no network: they run in a process of their own beside the rest, each sequence
    # in one of settings.workers processes, so that they take every core once the spiking trackers are done
    # (with one, CSRT and MIL alone kept one of two cores busy for about 170 s after the rest).
    opencv_pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
    opencv_job = opencv_pool.submit(run_opencv_trackers, settings.opencv, tests, output / "results",
                                    settings.workers)
    spiking = [RELEASE]
    reused: dict = {}
    # one pool of tracking workers for the validation sweep and the test runs: its workers import torch once
    with tracking_pool(settings.workers) as pool:
        if from_scratch:
            cfg = training_config(config, data, settings)
            chosen, trained, sweep = _train_from_scratch(cfg, output, report, data, pool, checks, seconds)
            checkpoint, summary = trained.checkpoint, trained.summary
            # A run that reuses the trained model keeps the phase times of the run that computed it.
            reused = earlier_seconds(report, checkpoint) if trained.check.reused else {}
            spiking += [TINY, PAPER_INFERENCE]
        else:
            cfg, chosen, checkpoint, sweep, summary = release_cfg, release_cfg, release_ckpt, {}, {}
        t = _step("the test splits: spiking trackers, OpenCV trackers, static box")
        for split, root in tests.items():
            results = output / "results" / split
            checks.append(run_split(release_cfg, release_ckpt, root, results / RELEASE, pool=pool).check)
            if from_scratch:
                checks += _test_split(cfg, chosen, checkpoint, root, results, pool)
        seconds["test"] = time.perf_counter() - t
    t = time.perf_counter()
    fps, opencv_checks = opencv_job.result()
    opencv_pool.shutdown()
    checks += opencv_checks
    seconds["opencv"] = time.perf_counter() - t  # what is left of it once the rest is done
    _step(f"evaluation, energy report, size bias and annotated video -> {report}")
    metrics, energy_runs = {}, {}
    host = host_stamp(chosen.train.seed)
    for split, root in tests.items():
        results = output / "results" / split
        sequences = list(build_dataset("synthetic", root))
        for name in spiking[:2]:  # from the per-frame times, also when reused
            fps[split][name] = results_fps(results / name, sequences)
        write_static_baseline(sequences, results / STATIC)
        names = [*spiking, *(k for k in fps[split] if k.startswith("opencv_")), STATIC]
        metrics[split] = evaluate({name: results / name for name in names}, root, report / split, split, host)
        energy_runs[split] = energy(results, spiking[:2], root, report / split)
    write_text_atomic(report / "metrics.json", json_text(metrics))
    if not from_scratch:
        save_config(chosen, report / "chosen_config.yaml")
    # the size bias on training pairs reads the weights' training sources; a benchmark's training split among
    # them (the shipped file's photo sequences) is the demo's own, so a fresh clone has it
    bias, one_step = one_step_diagnostics(on_demo_data(chosen, data), checkpoint, tests)
    annotated_video(report / "chosen_config.yaml", checkpoint, tests["photo_test"], report)
    seconds["total"] = time.perf_counter() - start
    if reused:
        seconds = {k: reused.get(k, v) for k, v in seconds.items()}
    n_val = ", ".join(f"{settings.plan(b).n_val} x {settings.plan(b).val_length} "
                      f"{b}" for b in BENCHMARKS)
    info = DemoReport(
        checkpoint=str(checkpoint), times_reused=bool(reused), seed=chosen.train.seed, host=host,
        size_rate=chosen.tracker.size_update_rate, val_sweep=sweep, size_bias=bias, one_step=one_step,
        train=summary, seconds=seconds, n_val=f"validation sequences {n_val}", reuse={c.path: c.status for c in checks},
        frames={f"{b}_test": settings.plan(b).test_frames for b in BENCHMARKS},
        batch=cfg.train.batch_size if from_scratch else None,
        precision="fp32" if cfg.train.amp == "off" else f"{cfg.train.amp} autocast",
        e_mac_pj=cfg.energy.e_mac_pj, e_ac_pj=cfg.energy.e_ac_pj, release=release, from_scratch=from_scratch)
    write_text_atomic(report / "demo.json", json_text(dataclasses.asdict(info)))
    summary_md = summary_table(metrics, energy_runs, fps, info)
    write_text_atomic(report / "summary.md", summary_md + "\n")
    if readme is not None:
        publish_readme(readme, summary_md, report / "photo_test" / "success.png")
    print(summary_md)
    lead = TINY if from_scratch else RELEASE
    return {"success_auc": {s: m["trackers"][lead]["success_auc"] for s, m in metrics.items()},
            "release_success_auc": {s: m["trackers"][RELEASE]["success_auc"] for s, m in metrics.items()},
            "csrt_success_auc": {s: m["trackers"].get(BAR_TRACKER, {}).get("success_auc") for s, m in metrics.items()},
            "size_rate": chosen.tracker.size_update_rate, "val_sweep": sweep, "seconds": seconds,
            "report": str(report), "checks": checks}
