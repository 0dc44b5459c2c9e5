"""``sbmvtrack profile`` (parameters, MACs, firing rates, energy and latency of a config) and
``sbmvtrack energy`` (firing rates and energy per frame of ``sbmvtrack test`` result folders).

What they report: :mod:`sbmvtrack.apps.profile_report` and :mod:`sbmvtrack.analysis.energy_analysis`.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

from sbmvtrack.analysis.energy_analysis import add_accuracy, analyze_run
from sbmvtrack.analysis.energy_text import format_report, report_json
from sbmvtrack.evaluation.results import folder_labels, write_json
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.errors import UsageError
from sbmvtrack.foundation.preflight import check_device, check_output_dir, check_output_file
from sbmvtrack.foundation.runtime import ThreadPolicy, apply_policy


@dataclass(frozen=True)
class ProfileOptions:
    config: Path
    checkpoint: Path | None = None  # default: a random init, as training starts it
    json: bool = False
    overrides: list[str] = field(default_factory=list)  # --set KEY=VALUE
    runs: int = 10  # timed forward passes (model-only latency)
    tracking_frames: int | None = None  # end-to-end tracking frames (None: as many as runs; 0: off)
    threads: int | None = None
    device: str = "cpu"
    backend: list[str] = field(default_factory=lambda: ["eager"])  # timed side by side
    precision: str = "fp32"
    thread_policy: ThreadPolicy | None = None  # set by the command line's entry before torch loads


def profile(opts: ProfileOptions) -> int:
    import torch  # start-up: the command line imports no torch before a command needs it

    from sbmvtrack.apps.profile_report import format_profile, profile_model
    from sbmvtrack.foundation.timing import probe_inputs
    from sbmvtrack.models import build_model, firing_init
    from sbmvtrack.models.checkpoint import load_inference_model
    from sbmvtrack.tracking.speed import backend_label, compare_backends, format_comparison

    check_device(opts.device)
    policy = opts.thread_policy or apply_policy(opts.threads)
    cfg = load_config(opts.config, opts.overrides)
    if opts.checkpoint:
        model, cfg = load_inference_model(opts.checkpoint, cfg)
    else:
        with torch.random.fork_rng():  # the random init is the config's seed's, so the report repeats
            torch.manual_seed(cfg.train.seed)
            model = build_model(cfg.model)
        if firing_init.applies(cfg.model):  # a random-init model, as training would start it
            firing_init.init_firing_band(model, probe_inputs(cfg, seed=1))
    frames = opts.runs if opts.tracking_frames is None else opts.tracking_frames
    report = profile_model(cfg, model, runs=0, device=opts.device, policy=policy)
    if opts.runs > 0 or frames > 0:
        speed = compare_backends(cfg, model, opts.backend, opts.runs, frames, opts.precision, opts.device,
                                 policy=policy)
        # top-level model_fps / tracking_fps: the first backend named (each backend has its own below)
        first = speed["backends"][backend_label(opts.backend[0], opts.precision)]
        report.update({k: first[k] for k in ("model_latency", "model_fps", "tracking_latency", "tracking_fps")
                       if k in first})
        report["speed"] = speed
        report["threads_choice"] = speed["threads_choice"]
        report["hardware"]["threads"] = speed["threads"]  # after a measured choice, the count it runs at
    if opts.json:
        print(json.dumps(report, default=_dataclass_dict))
    else:
        print(format_profile(report))
        if "speed" in report:
            print(format_comparison(report["speed"]))
    return 0


def _dataclass_dict(obj: object) -> dict:
    if hasattr(obj, "__dataclass_fields__"):
        return asdict(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


@dataclass(frozen=True)
class EnergyOptions:
    results: list[Path]
    json: bool = False
    plots: Path | None = None
    dataset: str | None = None  # with root: the accuracy of the power-accuracy plot
    root: Path | None = None
    convention: str = "ostrack"  # invalid-GT convention of the success AUC
    paper_points: bool = False  # the paper's reported (mJ, success) points on the plot
    output: Path | None = None  # also write the JSON report here


def energy(opts: EnergyOptions) -> int:
    if (opts.dataset is None) != (opts.root is None):
        raise UsageError("--dataset and --root go together")
    if opts.plots:
        check_output_dir(opts.plots, "--plots")
    if opts.output:
        check_output_file(opts.output, "--output")
    dirs = [Path(p).resolve() for p in opts.results]
    runs = [analyze_run(d, n) for d, n in zip(dirs, folder_labels(dirs), strict=True)]
    for run in runs:
        add_accuracy(run, opts.dataset, opts.root, opts.convention)
    if opts.plots:
        from sbmvtrack.analysis.plots import write_energy_plots  # matplotlib: only when plots are asked for

        written = write_energy_plots(runs, opts.plots, opts.paper_points)
        if not any(p.name.startswith("power_accuracy") for p in written):
            print("note: no power-accuracy plot (no run has an accuracy: pass --dataset and --root)",
                  file=sys.stderr)
        print(f"wrote {len(written)} plots to {opts.plots}", file=sys.stderr)
    if opts.output:
        write_json(opts.output, report_json(runs))
    print(json.dumps(report_json(runs)) if opts.json else format_report(runs))
    return 0
