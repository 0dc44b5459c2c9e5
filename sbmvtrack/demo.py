"""`sbmvtrack demo`: the whole system on the embedded default data, on a CPU, in a few minutes.

1. generate the synthetic UAV benchmark: a GOT-10k-layout training split and UAV123-layout validation and
   test splits, each from its own random stream (data/synthetic.py), so test sequences are never seen in
   training or tuning; the test split keeps the generator settings it always had;
2. train ``configs/sbmvtrack_tiny.yaml`` on the training split for a fixed number of optimizer steps, so the
   same seed gives the same weights on a busy machine as on a quiet one (only the time differs);
3. choose the tracker's scale damping (``tracker.size_update_rate``) on the **validation** split;
4. run the tracker on the **test** split with the chosen setting and with the paper's inference setting
   (1.0), beside OpenCV's CSRT, KCF and MIL and a "box stays where it started" baseline, and score all
   of them with the same OPE code (``ostrack`` convention);
5. write a report folder under ``OUTPUT/report``: metrics JSON, success / precision plots, the energy
   report, the size-bias diagnostics, the validation sweep, an annotated video and ``summary.md``.

The demo writes only under its output folder. ``--readme README.md`` (the maintainers' ``make readme-demo``)
also publishes the measured summary into the README's demo section.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import torch

from .config import Config, load_config, save_config, to_dict, write_text_atomic
from .energy import FORMULA

TINY = "sbmvtrack_tiny"
PAPER_INFERENCE = "sbmvtrack_tiny_paper_inference"  # the same weights, size_update_rate 1.0 (OSTrack, the paper)
STATIC = "static_baseline"
SIZE_RATES = (1.0, 0.5, 0.25)  # candidates of tracker.size_update_rate, compared on validation
BAR_TRACKER = "opencv_csrt"  # the tiny spiking tracker must beat this one's success AUC on the test split
# Training runs one torch thread beside its one loader worker: the same on every machine with >= 2 cores, so
# the weights are too (a reduction's order, hence its float result, can depend on the thread count).
TRAIN_THREADS = 1
README_START, README_END = "<!-- demo-summary:start -->", "<!-- demo-summary:end -->"


@dataclass(frozen=True)
class DemoSettings:
    n_train: int
    n_val: int
    n_test: int
    train_frames: int
    test_frames: int
    opencv: tuple[str, ...]
    workers: int  # tracking processes
    overrides: tuple[str, ...]


# The training budget is the tiny config's schedule (epochs x pairs_per_epoch / batch optimizer steps), a
# count, never a wall-clock time. The whole demo stays within 8 minutes on 2 quiet cores
# (benchmarks/bench_demo.py prints the phase times).
FULL = DemoSettings(n_train=200, n_val=8, n_test=8, train_frames=50, test_frames=250, opencv=("csrt", "kcf", "mil"),
                    workers=2, overrides=())
SMOKE = DemoSettings(n_train=3, n_val=2, n_test=2, train_frames=12, test_frames=16, opencv=("kcf",), workers=1,
                     overrides=("train.max_steps=2", "train.batch_size=4", "data.pairs_per_epoch=8",
                                "data.num_workers=0", "data.max_gap=8", "train.log_every=1"))


def default_config_path() -> Path:
    here = Path("configs/sbmvtrack_tiny.yaml")
    return here if here.is_file() else Path(__file__).resolve().parent.parent / "configs" / "sbmvtrack_tiny.yaml"


def _step(msg: str) -> float:
    print(f"[demo] {msg}", file=sys.stderr, flush=True)
    return time.perf_counter()


def make_data(out: Path, s: DemoSettings) -> Path:
    """The synthetic benchmark under ``out``, reused when an earlier run generated the same one."""
    from .data.synthetic import MANIFEST, generate_synthetic

    manifest = out / MANIFEST
    want = {"train": s.n_train, "val": s.n_val, "test": s.n_test, "test_frames": s.test_frames,
            "train_frames": s.train_frames}
    if manifest.is_file():
        m = json.loads(manifest.read_text())
        have = {"train": m["train"]["sequences"], "val": m.get("val", {}).get("sequences"),
                "test": m["test"]["sequences"], "test_frames": m["test"]["frames"],
                "train_frames": m["train"]["frames"]}
        if have == want:
            return out
        shutil.rmtree(out)
    generate_synthetic(out, s.n_train, s.n_test, seed=0, frames=s.test_frames, train_frames=s.train_frames,
                       n_val=s.n_val)
    return out


def training_config(cfg_path: Path, data_root: Path, s: DemoSettings) -> Config:
    """The config trained on ``data_root`` for its full schedule (no wall-clock limit)."""
    return load_config(cfg_path, [f"data.datasets.0.root={data_root}", "train.max_minutes=null", *s.overrides])


def train_tiny(cfg: Config, run_dir: Path) -> tuple[Path, dict]:
    from .training.trainer import train

    final = run_dir / "model_final.pt"
    if final.is_file():  # a finished earlier demo run: reuse its weights
        summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").is_file() else {}
        return final, summary
    before = torch.get_num_threads()
    torch.set_num_threads(TRAIN_THREADS)
    try:
        return final, train(cfg, run_dir, resume=True)
    finally:
        torch.set_num_threads(before)


def with_size_rate(cfg: Config, rate: float) -> Config:
    return dataclasses.replace(cfg, tracker=dataclasses.replace(cfg.tracker, size_update_rate=rate))


def run_tracker(cfg: Config, checkpoint: Path, root: Path, out_dir: Path, workers: int) -> dict[str, float]:
    """The spiking tracker over one synthetic split into ``out_dir`` (resumable); sequence -> FPS."""
    from .data.datasets import build_dataset
    from .evaluation.runner import RunSpec, prepare_output, run_benchmark
    from .training.checkpoint import load_inference_model

    model, cfg = load_inference_model(checkpoint, cfg)
    names = build_dataset("synthetic", root).sequence_names()
    spec = RunSpec(str(checkpoint.resolve()), to_dict(cfg), "synthetic", str(root.resolve()),
                   str(out_dir.resolve()), False, "cpu", 1)
    prepare_output(spec, model)
    return run_benchmark(spec, names, workers=workers)


def score(result_dirs: dict[str, Path], root: Path) -> tuple[list, list]:
    from .data.datasets import build_dataset
    from .evaluation.report import evaluate_results_dir

    sequences = list(build_dataset("synthetic", root))
    return [evaluate_results_dir(d, sequences, "ostrack", False, name) for name, d in result_dirs.items()], sequences


def choose_size_rate(cfg: Config, checkpoint: Path, val_root: Path, out: Path, workers: int) -> tuple[float, dict]:
    """The candidate of SIZE_RATES with the best validation success AUC (ties go to the larger rate)."""
    dirs = {}
    for rate in SIZE_RATES:
        dirs[rate] = out / f"size_rate_{rate:g}"
        run_tracker(with_size_rate(cfg, rate), checkpoint, val_root, dirs[rate], workers)
    evals, _ = score({f"{r:g}": d for r, d in dirs.items()}, val_root)
    sweep = {float(ev.name): 100.0 * ev.summary.success_auc for ev in evals}
    best = max(SIZE_RATES, key=lambda r: (round(sweep[r], 6), r))
    return best, sweep


def run_opencv_trackers(trackers: tuple[str, ...], root: Path, out: Path, workers: int) -> dict[str, float]:
    from .data.datasets import build_dataset
    from .evaluation.baselines import opencv_name, run_opencv

    sequences = list(build_dataset("synthetic", root))
    return {opencv_name(t): run_opencv(t, sequences, out / opencv_name(t), workers) for t in trackers}


def evaluate(result_dirs: dict[str, Path], test_root: Path, report: Path) -> dict:
    from .evaluation.report import to_json, write_plots

    evals, sequences = score(result_dirs, test_root)
    metrics = to_json(evals, sequences, "synthetic", "ostrack", False, attributes=True)
    write_text_atomic(report / "metrics.json", json.dumps(metrics, indent=1) + "\n")
    write_plots(evals, sequences, report, "synthetic", "ostrack", attributes=False)
    return metrics


def energy(results: Path, test_root: Path, report: Path) -> dict:
    from .evaluation.energy_analysis import add_accuracy, analyze_run
    from .evaluation.energy_text import format_report, report_json
    from .evaluation.plots import write_energy_plots

    run = analyze_run(results, TINY)
    add_accuracy(run, "synthetic", str(test_root))
    blob = report_json([run])
    write_text_atomic(report / "energy.json", json.dumps(blob, indent=1) + "\n")
    write_text_atomic(report / "energy.txt", format_report([run]) + "\n")
    write_energy_plots([run], report)
    return blob["datasets"][run.dataset]["runs"][run.name]


def size_bias(cfg: Config, checkpoint: Path, test_root: Path) -> dict:
    from .data.datasets import build_dataset
    from .evaluation.diagnostics import bias_on_gt_crops, bias_on_training_pairs
    from .training.checkpoint import load_inference_model

    model, cfg = load_inference_model(checkpoint, cfg)
    return {"training_pairs": bias_on_training_pairs(model, cfg).to_dict(),
            "gt_crops_test": bias_on_gt_crops(model, cfg, list(build_dataset("synthetic", test_root))).to_dict()}


def annotated_video(config: Path, checkpoint: Path, test_root: Path, report: Path) -> Path:
    from .cli import main as cli_main
    from .data.datasets import build_dataset

    seq = build_dataset("synthetic", test_root)[0]
    box = ",".join(f"{v:.2f}" for v in seq.boxes[0])
    out = report / f"{seq.name}_tracked.mp4"
    code = cli_main(["track", str(Path(seq.frames[0]).parent), "--init", box, "--checkpoint", str(checkpoint),
                     "--config", str(config), "--out", str(out), "--results", str(report / f"{seq.name}_tracked.txt")])
    if code != 0:
        raise RuntimeError(f"sbmvtrack track failed on {seq.name} (exit {code})")
    return out


def _row(name: str, m: dict, extra: str) -> str:
    return f"| {name} | {m['success_auc']:.1f} | {m['precision']:.1f} | {m['norm_precision']:.1f} | {extra} |"


def summary_table(metrics: dict, energy_run: dict, fps: dict[str, float], info: dict) -> str:
    t = metrics["trackers"]
    rate = info["size_rate"]
    mj, ann, sfr = energy_run["energy_mj"], energy_run["dense_ann_mj"], energy_run["avg_sfr"]
    lines = [
        f"Synthetic UAV benchmark, held-out **test** split ({metrics['sequences']} sequences x "
        f"{info['test_frames']} frames, the generator settings it always had), OPE, convention "
        f"`{metrics['convention']}`:",
        "",
        "| tracker | success AUC | precision@20 | norm. precision | mJ/frame | dense ANN mJ | Avg SFR "
        "| FPS (CPU, 1 thread) |",
        "|---|---|---|---|---|---|---|---|",
        _row(f"{TINY} (trained here; size_update_rate {rate:g}, chosen on validation)", t[TINY],
             f"{mj:.4f} | {ann:.4f} | {sfr:.3f} | {fps[TINY]:.1f}"),
        _row("same weights, size_update_rate 1.0 (paper inference)", t[PAPER_INFERENCE], "- | - | - | -"),
    ]
    for name in sorted(k for k in t if k.startswith("opencv_")):
        lines.append(_row(f"OpenCV {name.removeprefix('opencv_').upper()}", t[name], f"- | - | - | {fps[name]:.1f}"))
    lines.append(_row("static baseline (initial box)", t[STATIC], "- | - | - | -"))
    sweep = ", ".join(f"{r:g}: {a:.1f}" for r, a in info["val_sweep"].items())
    bar = t.get(BAR_TRACKER)
    gap = t[TINY]["success_auc"] - bar["success_auc"] if bar else float("nan")
    paper_gap = t[TINY]["success_auc"] - t[PAPER_INFERENCE]["success_auc"]
    bias = info["size_bias"]
    lines += [
        "",
        f"Bar (tiny spiking tracker above OpenCV CSRT on test): {'met' if gap > 0 else 'NOT met'} ({gap:+.1f} AUC).",
        f"Validation sweep of tracker.size_update_rate (success AUC on {info['n_val']} validation sequences): "
        f"{sweep}; chosen {rate:g}. Paper inference is {paper_gap:.1f} AUC below the chosen row.",
        f"Size bias, mean log(pred/GT) w / h (IoU): training pairs {bias['training_pairs']['log_w']:+.3f} / "
        f"{bias['training_pairs']['log_h']:+.3f} ({bias['training_pairs']['iou']:.2f}); test frames cropped at "
        f"the ground truth {bias['gt_crops_test']['log_w']:+.3f} / {bias['gt_crops_test']['log_h']:+.3f} "
        f"({bias['gt_crops_test']['iou']:.2f}).",
        f"Training: {info['train'].get('steps', '?')} steps (fixed), batch {info['batch']}, {info['precision']}, "
        f"{info['seconds']['train']:.0f} s; whole demo {info['seconds']['total']:.0f} s (data "
        f"{info['seconds']['data']:.0f} s, validation {info['seconds']['val']:.0f} s, test "
        f"{info['seconds']['test']:.0f} s, OpenCV beyond training {info['seconds']['opencv']:.0f} s)"
        + ("; times of the earlier run whose outputs this one reused." if info.get("times_reused") else "."),
        f"Firing rates on the normalized 0..1 scale; energy {FORMULA} (E_MAC {info['e_mac_pj']} pJ, "
        f"E_AC {info['e_ac_pj']} pJ).",
    ]
    return "\n".join(lines)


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


def run_demo(output: Path, settings: DemoSettings, config: Path, readme: Path | None = None) -> dict:
    from .evaluation.baselines import results_fps, write_static_baseline

    start = time.perf_counter()
    seconds: dict[str, float] = {}
    report = output / "report"
    report.mkdir(parents=True, exist_ok=True)
    # A rerun over finished outputs reuses them; its summary keeps the times of the run that computed them.
    reused = earlier_seconds(report, output / "train" / "model_final.pt")
    t = _step(f"1/5 synthetic benchmark (train / val / test) -> {output / 'data'}")
    data = make_data(output / "data", settings)
    seconds["data"] = time.perf_counter() - t
    cfg = training_config(config, data, settings)
    # The OpenCV trackers need no training: they run on the core that training leaves to its one loader
    # worker, in a process of their own, while the network trains (the weights do not depend on load).
    opencv_pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
    opencv_job = opencv_pool.submit(run_opencv_trackers, settings.opencv, data / "test", output / "results", 1)
    t = _step(f"2/5 training {config} ({cfg.train.epochs} epochs x {cfg.data.pairs_per_epoch} pairs) -> "
              f"{output / 'train'}")
    checkpoint, train_summary = train_tiny(cfg, output / "train")
    seconds["train"] = time.perf_counter() - t
    t = _step(f"3/5 choosing tracker.size_update_rate among {SIZE_RATES} on the validation split")
    rate, sweep = choose_size_rate(cfg, checkpoint, data / "val", output / "val", settings.workers)
    chosen = with_size_rate(cfg, rate)
    save_config(chosen, report / "chosen_config.yaml")
    seconds["val"] = time.perf_counter() - t
    t = _step("4/5 the test split: spiking tracker (chosen and paper inference), OpenCV trackers, static box")
    results = output / "results"
    run_tracker(chosen, checkpoint, data / "test", results / TINY, settings.workers)
    if rate == 1.0:  # the chosen setting is the paper's: the same run serves both rows
        shutil.copytree(results / TINY, results / PAPER_INFERENCE, dirs_exist_ok=True)
    else:
        run_tracker(with_size_rate(cfg, 1.0), checkpoint, data / "test", results / PAPER_INFERENCE, settings.workers)
    seconds["test"] = time.perf_counter() - t
    t = time.perf_counter()
    fps = opencv_job.result()
    opencv_pool.shutdown()
    seconds["opencv"] = time.perf_counter() - t  # what is left of it once training and testing are done
    from .data.datasets import build_dataset

    test_sequences = list(build_dataset("synthetic", data / "test"))
    fps[TINY] = results_fps(results / TINY, test_sequences)  # from the per-frame times, also when reused
    write_static_baseline(test_sequences, results / STATIC)
    _step(f"5/5 evaluation, energy report, size bias and annotated video -> {report}")
    names = [TINY, PAPER_INFERENCE, *(k for k in fps if k.startswith("opencv_")), STATIC]
    metrics = evaluate({name: results / name for name in names}, data / "test", report)
    energy_run = energy(results / TINY, data / "test", report)
    bias = size_bias(chosen, checkpoint, data / "test")
    annotated_video(report / "chosen_config.yaml", checkpoint, data / "test", report)
    seconds["total"] = time.perf_counter() - start
    if reused:
        seconds = {k: reused.get(k, v) for k, v in seconds.items()}
    info = {"checkpoint": str(checkpoint), "times_reused": bool(reused),
            "size_rate": rate, "val_sweep": sweep, "size_bias": bias, "train": train_summary, "seconds": seconds,
            "n_val": settings.n_val, "test_frames": settings.test_frames, "batch": cfg.train.batch_size,
            "precision": "fp32" if cfg.train.amp == "off" else f"{cfg.train.amp} autocast",
            "e_mac_pj": cfg.energy.e_mac_pj, "e_ac_pj": cfg.energy.e_ac_pj}
    write_text_atomic(report / "demo.json", json.dumps(info, indent=1, default=str) + "\n")
    summary = summary_table(metrics, energy_run, fps, info)
    write_text_atomic(report / "summary.md", summary + "\n")
    if readme is not None:
        publish_readme(readme, summary, report / "success.png")
    print(summary)
    t_ = metrics["trackers"]
    return {"success_auc": t_[TINY]["success_auc"], "static_success_auc": t_[STATIC]["success_auc"],
            "size_rate": rate, "seconds": seconds, "report": str(report)}


def cmd_demo(args: argparse.Namespace) -> int:
    settings = SMOKE if args.smoke else FULL
    readme = Path(args.readme) if getattr(args, "readme", None) else None
    config = Path(args.config) if getattr(args, "config", None) else default_config_path()
    run_demo(Path(args.output), settings, config, readme)
    return 0
