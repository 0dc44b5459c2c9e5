"""`sbmvtrack energy`: firing rates and energy per frame of one or more `sbmvtrack test` result folders.

Input: the folder that :mod:`sbmvtrack.evaluation.runner` writes, i.e. ``run_info.json`` (config,
``neuron_levels`` D, ``timesteps`` T and the layer table) and one ``<seq>_rates.json`` per finished
sequence (the neuron's normalized rate averaged over that sequence's tracked frames).

What is reported, per dataset and per run:

- **Firing rates.** Each NI-LIF neuron's rate is averaged over the frames of each sequence (done by
  the runner), then over the sequences with equal weight (done here). Per-layer rates are the rate
  of the neuron that feeds each synaptic layer. The **Avg SFR** is the plain mean of the per-neuron
  rates. Scale: normalized 0..1, r = mean(S) where S in {0, 1/D, ..., 1}; SpikeTrack's hooks report
  D * r (0..D), which is printed beside it.
- **Energy.** ``E = E_MAC * MACs_stem + E_AC * sum_l T * D * r_l * MACs_l`` via
  :func:`sbmvtrack.energy.estimate_energy`, with the constants of the run's config. E is linear in
  the rates, so E of the sequence-averaged rates equals the equal-weight mean of per-sequence E.
- **Baseline.** The dense ANN-equivalent: every MAC of the same network at E_MAC.
- **Accuracy** (optional): the success AUC of the same sequences, from
  :mod:`sbmvtrack.evaluation.report`, for the power-accuracy plot (paper Fig. 1 style).

How the templates are counted (checked against ``models/sbmvtrack.py`` and ``tracking/online.py``):
RPM pastes Z1, Z2 and X into one canvas, so the single forward pass of every tracked frame already
processes both templates; the layer table's MACs and the recorded rates both come from that canvas
pass. A template update is a crop of the current frame (no forward pass, 0 MACs). The first frame
of a sequence only builds the templates (a crop, no forward pass), so "per frame" means per tracked
frame.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sbmvtrack.accounting import LayerCost, stage_of
from sbmvtrack.config import Config, ConfigError, from_dict
from sbmvtrack.energy import FORMULA, EnergyEstimate, average_firing_rate, estimate_energy
from sbmvtrack.evaluation.results import ResultFileError, read_json, result_stem, write_json

RATE_SCALE = ("normalized 0..1: r = mean(S), S in {0, 1/D, ..., 1} (SpikeTrack's hooks report D*r, 0..D); "
              "averaged over the tracked frames of each sequence, then over sequences with equal weight")
TEMPLATE_ACCOUNTING = (
    "RPM puts Z1, Z2 and the search region on one canvas, so every tracked frame's single forward pass "
    "already includes both templates (the layer-table MACs and the recorded rates cover the whole canvas; "
    "the head runs on the search tokens only); "
    "a template update is a crop of the current frame with no extra forward pass (0 MACs); the first frame "
    "only builds the templates (no forward pass), so energy is per tracked frame")
RUN_INFO = "run_info.json"
RATES_SUFFIX = "_rates.json"

# Paper Table 1 (success AUC %, power mJ): reference points only, never measured here.
PAPER_SUCCESS = {
    "SBMVTrack": {"uavtrack112": 70.1, "uavdt": 64.8, "visdrone2018": 70.0, "uav123": 68.0},
    "SBMVTrack-S": {"uavtrack112": 70.1, "uavdt": 63.8, "visdrone2018": 66.5, "uav123": 66.6},
    "SpikeTrack": {"uavtrack112": 69.2, "uavdt": 56.3, "visdrone2018": 60.3, "uav123": 67.5},
}
PAPER_POWER_MJ = {"SBMVTrack": 4.4, "SBMVTrack-S": 2.5, "SpikeTrack": 8.1}


class EnergyReportError(ValueError):
    """A results folder cannot be reported on; the message names the file (and the key)."""


@dataclass
class SequenceRates:
    name: str
    frames: int
    rates: dict[str, float]
    template_updates: int


@dataclass
class RunEnergy:
    """One results folder: its sequence-averaged rates and the energy estimate built from them."""

    name: str
    results_dir: Path
    dataset: str
    root: str | None
    config: Config
    table: list[LayerCost]
    sequences: list[SequenceRates]
    rates: dict[str, float]
    estimate: EnergyEstimate
    unfinished: list[str] = field(default_factory=list)
    no_frames: list[str] = field(default_factory=list)
    success_auc: float | None = None  # 0..1, set when an accuracy source is known
    accuracy_note: str = ""

    @property
    def avg_sfr(self) -> float:
        return average_firing_rate(self.rates)

    @property
    def template_updates(self) -> int:
        return sum(s.template_updates for s in self.sequences)


# ----------------------------------------------------------------------------------------------
# Reading a results folder
# ----------------------------------------------------------------------------------------------


def _require(obj: dict, key: str, types: type | tuple, path: Path):
    if not isinstance(obj, dict) or key not in obj:
        raise EnergyReportError(f"{path}: missing key '{key}'")
    value = obj[key]
    if not isinstance(value, types) or isinstance(value, bool):
        raise EnergyReportError(f"{path}: key '{key}' has a bad value {value!r}")
    return value


def parse_layer_table(rows: list, path: Path) -> list[LayerCost]:
    """``run_info.json``'s ``layer_table`` back into :class:`LayerCost` rows (validated)."""
    if not isinstance(rows, list) or not rows:
        raise EnergyReportError(f"{path}: 'layer_table' must be a non-empty list")
    table = []
    for i, row in enumerate(rows):
        where = f"layer_table[{i}]"
        if not isinstance(row, dict):
            raise EnergyReportError(f"{path}: {where} must be an object")
        name, fed_by, macs = row.get("name"), row.get("fed_by"), row.get("macs")
        if not isinstance(name, str) or not (fed_by is None or isinstance(fed_by, str)):
            raise EnergyReportError(f"{path}: {where} needs a string 'name' and a string or null 'fed_by'")
        if not isinstance(macs, int) or isinstance(macs, bool) or macs < 0:
            raise EnergyReportError(f"{path}: {where}.macs must be a non-negative integer, got {macs!r}")
        table.append(LayerCost(name, fed_by, macs, str(row.get("kind", ""))))
    return table


def load_run_info(results_dir: Path) -> dict:
    path = results_dir / RUN_INFO
    if not path.is_file():
        raise EnergyReportError(f"{results_dir}: no {RUN_INFO} (not a `sbmvtrack test` results folder)")
    try:
        info = read_json(path)
    except ResultFileError as err:
        raise EnergyReportError(str(err)) from err
    if not isinstance(info, dict):
        raise EnergyReportError(f"{path}: expected a JSON object")
    scale = info.get("rate_scale", "normalized")
    if scale != "normalized":
        raise EnergyReportError(f"{path}: rate_scale is '{scale}', only 'normalized' (0..1) is supported")
    return info


def read_sequence_rates(path: Path) -> SequenceRates:
    """One ``<seq>_rates.json``: frames >= 0, rates in [0, 1], template_updates >= 0."""
    try:
        record = read_json(path)
    except ResultFileError as err:
        raise EnergyReportError(str(err)) from err
    frames = _require(record, "frames", int, path)
    rates = _require(record, "rates", dict, path)
    updates = _require(record, "template_updates", int, path)
    if frames < 0 or updates < 0:
        raise EnergyReportError(f"{path}: 'frames' and 'template_updates' must be >= 0")
    clean = {}
    for neuron, rate in rates.items():
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 0.0 <= rate <= 1.0:
            raise EnergyReportError(f"{path}: rates.{neuron} = {rate!r} is not a normalized rate in [0, 1]")
        clean[neuron] = float(rate)
    return SequenceRates(path.name[: -len(RATES_SUFFIX)], frames, clean, updates)


def collect_sequences(results_dir: Path) -> tuple[list[SequenceRates], list[str]]:
    """Finished sequences' rate records (sorted by name) and the names of unfinished ones."""
    from sbmvtrack.evaluation.runner import is_finished

    records, unfinished = [], []
    for path in sorted(results_dir.glob(f"*{RATES_SUFFIX}")):
        name = path.name[: -len(RATES_SUFFIX)]
        if not is_finished(results_dir, name):
            unfinished.append(name)
            continue
        records.append(read_sequence_rates(path))
    return records, unfinished


def average_rates(records: list[SequenceRates], results_dir: Path) -> dict[str, float]:
    """Equal-weight mean over sequences of each neuron's per-sequence rate (the neuron sets must agree)."""
    if not records:
        raise EnergyReportError(f"{results_dir}: no finished sequence with tracked frames")
    names = set(records[0].rates)
    for rec in records[1:]:
        if set(rec.rates) != names:
            diff = sorted(names.symmetric_difference(rec.rates))
            raise EnergyReportError(f"{results_dir / (rec.name + RATES_SUFFIX)}: neurons differ from "
                                    f"{records[0].name}{RATES_SUFFIX}: {', '.join(diff[:5])}")
    return {n: float(np.mean([rec.rates[n] for rec in records])) for n in records[0].rates}


def analyze_run(results_dir: str | Path, name: str | None = None) -> RunEnergy:
    """Read a results folder and build its energy estimate from the sequence-averaged rates."""
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise EnergyReportError(f"results folder not found: {results_dir}")
    info = load_run_info(results_dir)
    info_path = results_dir / RUN_INFO
    try:
        cfg = from_dict(Config, _require(info, "config", dict, info_path), f"{info_path} (config)")
    except ConfigError as err:
        raise EnergyReportError(str(err)) from err
    table = parse_layer_table(info.get("layer_table"), info_path)
    levels = _require(info, "neuron_levels", int, info_path) if "neuron_levels" in info else cfg.model.neuron_levels
    steps = _require(info, "timesteps", int, info_path) if "timesteps" in info else cfg.model.timesteps
    records, unfinished = collect_sequences(results_dir)
    tracked = [r for r in records if r.frames > 0]
    rates = average_rates(tracked, results_dir)
    try:
        est = estimate_energy(table, rates, cfg.energy.e_mac_pj, cfg.energy.e_ac_pj, levels, steps)
    except KeyError as err:
        raise EnergyReportError(f"{results_dir}: the rate files do not match the layer table: {err}") from err
    root = info.get("root") if isinstance(info.get("root"), str) else None
    return RunEnergy(name or results_dir.name, results_dir, str(info.get("dataset", "unknown")), root,
                     cfg, table, tracked, rates, est, unfinished, [r.name for r in records if r.frames == 0])


# ----------------------------------------------------------------------------------------------
# Accuracy for the power-accuracy plot
# ----------------------------------------------------------------------------------------------


def add_accuracy(run: RunEnergy, dataset: str | None, root: str | None, convention: str = "ostrack") -> None:
    """Set ``run.success_auc`` from ``--dataset/--root``, else from the run's own dataset root if present."""
    from sbmvtrack.data.datasets import DATASET_NAMES, build_benchmark
    from sbmvtrack.evaluation.report import UAV_TAG_DATASETS, evaluate_results_dir

    if run.dataset not in DATASET_NAMES:
        run.accuracy_note = f"{RUN_INFO} names no known dataset ('{run.dataset}'): no accuracy"
        return
    if dataset is not None and dataset != run.dataset:
        run.accuracy_note = f"run is on '{run.dataset}', not --dataset '{dataset}': no accuracy"
        return
    root = root if dataset is not None else run.root
    if root is None or not Path(root).is_dir():
        run.accuracy_note = "no dataset root available (pass --dataset and --root): no accuracy"
        return
    ds = build_benchmark(run.dataset, root)
    wanted = {s.name for s in run.sequences}  # file stems: plain or pytracking names
    sequences = [ds.get_sequence(n) for n in ds.sequence_names()
                 if n in wanted or result_stem(run.dataset, n, "pytracking") in wanted]
    if len(sequences) != len(wanted):
        missing = sorted(wanted - {s.name for s in sequences})
        raise EnergyReportError(f"{root}: dataset '{run.dataset}' has no sequence(s) {', '.join(missing[:5])}")
    ev = evaluate_results_dir(run.results_dir, sequences, convention, run.dataset in UAV_TAG_DATASETS, run.name)
    run.success_auc = ev.summary.success_auc
    run.accuracy_note = f"success AUC on {len(sequences)} sequences of {run.dataset} ({convention} convention)"


# ----------------------------------------------------------------------------------------------
# Output
# ----------------------------------------------------------------------------------------------


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else value


def run_to_json(run: RunEnergy) -> dict:
    est, cfg = run.estimate, run.config
    per_seq = {}
    for s in run.sequences:
        e = estimate_energy(run.table, s.rates, est.e_mac_pj, est.e_ac_pj, est.levels, est.timesteps)
        per_seq[s.name] = {"frames": s.frames, "avg_sfr": average_firing_rate(s.rates), "energy_mj": e.energy_mj,
                           "template_updates": s.template_updates}
    return {
        "results_dir": str(run.results_dir), "config": cfg.name, "dataset": run.dataset,
        "sequences": len(run.sequences), "tracked_frames": sum(s.frames for s in run.sequences),
        "unfinished_sequences": run.unfinished, "sequences_without_tracked_frames": run.no_frames,
        "avg_sfr": run.avg_sfr, "avg_sfr_0_to_D": est.levels * run.avg_sfr, "neurons": len(run.rates),
        "energy_mj": est.energy_mj, "energy_mac_mj": est.mac_energy_mj, "energy_ac_mj": est.ac_energy_mj,
        "dense_ann_mj": est.dense_ann_mj, "macs_total": est.macs_total,
        "e_mac_pj": est.e_mac_pj, "e_ac_pj": est.e_ac_pj, "neuron_levels": est.levels, "timesteps": est.timesteps,
        "template_updates": run.template_updates, "template_update_macs": 0,
        "success_auc": None if run.success_auc is None else _finite(100.0 * run.success_auc),
        "accuracy_note": run.accuracy_note,
        "neuron_rates": run.rates,
        "layers": [{"name": l.name, "fed_by": l.fed_by, "macs": l.macs, "firing_rate": l.firing_rate,
                    "energy_mj": l.energy_mj} for l in est.layers],
        "per_sequence": per_seq,
    }


def report_json(runs: list[RunEnergy]) -> dict:
    datasets: dict[str, dict] = {}
    for run in runs:
        datasets.setdefault(run.dataset, {"runs": {}})["runs"][run.name] = run_to_json(run)
    return {"energy_formula": FORMULA, "rate_scale": RATE_SCALE, "template_accounting": TEMPLATE_ACCOUNTING,
            "energy_unit": "mJ per tracked frame", "datasets": datasets}


def format_run(run: RunEnergy) -> str:
    est = run.estimate
    frames = sum(s.frames for s in run.sequences)
    lines = [f"run {run.name} (config {run.config.name}; {run.results_dir})",
             f"  {len(run.sequences)} sequences, {frames} tracked frames"
             + (f"; {len(run.unfinished)} unfinished sequence(s) left out" if run.unfinished else "")
             + (f"; {len(run.no_frames)} with no tracked frame left out" if run.no_frames else ""),
             f"  Avg SFR {run.avg_sfr:.4f} (normalized 0..1, mean of {len(run.rates)} NI-LIF neurons; "
             f"x D={est.levels}: {est.levels * run.avg_sfr:.4f} on the 0..D scale)",
             f"  energy {est.energy_mj:.4f} mJ/frame = {est.mac_energy_mj:.4f} mJ MAC (stem) + "
             f"{est.ac_energy_mj:.4f} mJ AC; E_MAC={est.e_mac_pj} pJ, E_AC={est.e_ac_pj} pJ, "
             f"T={est.timesteps}, D={est.levels}",
             f"  dense ANN equivalent {est.dense_ann_mj:.4f} mJ/frame ({est.macs_total / 1e9:.4f} GMACs x "
             f"{est.e_mac_pj} pJ); spiking / dense = {est.energy_mj / max(est.dense_ann_mj, 1e-30):.3f}",
             f"  template updates: {run.template_updates} in total "
             f"({run.template_updates / max(len(run.sequences), 1):.2f} per sequence), 0 extra MACs each"]
    if run.success_auc is not None:
        lines.append(f"  {run.accuracy_note}: {100.0 * run.success_auc:.1f}")
    elif run.accuracy_note:
        lines.append(f"  accuracy: {run.accuracy_note}")
    lines.append(f"  {'layer':<48} {'fed by rate':>11} {'MMACs':>10} {'mJ':>9}")
    for l in est.layers:
        rate = "stem (MAC)" if l.firing_rate is None else f"{l.firing_rate:.4f}"
        lines.append(f"  {l.name:<48} {rate:>11} {l.macs / 1e6:>10.3f} {l.energy_mj:>9.5f}")
    return "\n".join(lines)


def format_report(runs: list[RunEnergy]) -> str:
    lines = [f"energy per tracked frame: {FORMULA}", f"firing-rate scale: {RATE_SCALE}",
             f"templates: {TEMPLATE_ACCOUNTING}"]
    for dataset in sorted({r.dataset for r in runs}):
        lines += ["", f"== dataset {dataset} =="]
        lines += [format_run(r) for r in runs if r.dataset == dataset]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Plots
# ----------------------------------------------------------------------------------------------


def firing_rate_plot(run: RunEnergy, path: str | Path) -> None:
    """Bar chart of per-layer (per NI-LIF neuron) rates, coloured by stage, with the Avg SFR line."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sbmvtrack.evaluation.plots import save_figure

    names = list(run.rates)  # the recorder's order: the order the neurons fire in the forward pass
    stages = [stage_of(n) for n in names]
    palette = {s: f"C{i % 10}" for i, s in enumerate(dict.fromkeys(stages))}
    fig = Figure(figsize=(max(6.0, 0.12 * len(names) + 2.0), 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    ax.bar(np.arange(len(names)), [run.rates[n] for n in names], color=[palette[s] for s in stages])
    ax.axhline(run.avg_sfr, color="k", linestyle="--", linewidth=1, label=f"Avg SFR {run.avg_sfr:.3f}")
    for stage, color in palette.items():
        ax.bar([0], [0], color=color, label=stage)
    ax.set_xticks(np.arange(len(names)), [n.removeprefix("backbone.") for n in names], rotation=90, fontsize=5)
    ax.set_ylabel("firing rate (normalized 0..1)")
    ax.set_title(f"Per-layer firing rates: {run.name} on {run.dataset} ({len(run.sequences)} sequences)")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(True, axis="y", alpha=0.3)
    save_figure(fig, path)


def paper_points(dataset: str) -> list[tuple[str, float, float]]:
    """(label, mJ, success AUC %) of the paper's table for ``dataset``; empty when it has none."""
    return [(f"{name} (paper)", PAPER_POWER_MJ[name], table[dataset])
            for name, table in PAPER_SUCCESS.items() if dataset in table]


def power_accuracy_plot(runs: list[RunEnergy], dataset: str, path: str | Path, with_paper: bool = False) -> None:
    """Fig. 1 style: success AUC over mJ per frame, measured runs filled, paper numbers hollow grey."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from sbmvtrack.evaluation.plots import save_figure

    fig = Figure(figsize=(6.0, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for run in runs:
        x, y = run.estimate.energy_mj, 100.0 * run.success_auc
        ax.scatter([x], [y], s=80, color="tab:red", marker="*", zorder=3)
        ax.annotate(f"{run.name} ({x:.2f} mJ, {y:.1f})", (x, y), textcoords="offset points", xytext=(5, 4),
                    fontsize=8)
    points = paper_points(dataset) if with_paper else []
    for label, x, y in points:
        ax.scatter([x], [y], s=50, facecolors="none", edgecolors="tab:gray", zorder=2)
        ax.annotate(label, (x, y), textcoords="offset points", xytext=(5, -10), fontsize=8, color="tab:gray")
    xs = [r.estimate.energy_mj for r in runs] + [x for _, x, _ in points]
    ys = [100.0 * r.success_auc for r in runs] + [y for _, _, y in points]
    ax.set_xlim(0.0, 1.3 * max(xs))  # power starts at zero, as in the paper's Fig. 1
    ax.set_ylim(max(0.0, min(ys) - 10.0), min(100.0, max(ys) + 10.0))
    ax.set_xlabel("estimated energy per frame (mJ)")
    ax.set_ylabel("success AUC (%)")
    note = "; hollow grey: paper's reported numbers" if points else ""
    ax.set_title(f"Power-accuracy on {dataset}{note}", fontsize=9)
    ax.grid(True, alpha=0.3)
    save_figure(fig, path)


def _file_safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def write_plots(runs: list[RunEnergy], out_dir: str | Path, with_paper: bool = False) -> list[Path]:
    out_dir = Path(out_dir)
    written = []
    for run in runs:
        path = out_dir / f"firing_rates_{_file_safe(run.dataset)}_{_file_safe(run.name)}.png"
        firing_rate_plot(run, path)
        written.append(path)
    for dataset in sorted({r.dataset for r in runs}):
        scored = [r for r in runs if r.dataset == dataset and r.success_auc is not None
                  and math.isfinite(r.success_auc)]
        if scored:
            path = out_dir / f"power_accuracy_{_file_safe(dataset)}.png"
            power_accuracy_plot(scored, dataset, path, with_paper)
            written.append(path)
    return written


# ----------------------------------------------------------------------------------------------
# Command
# ----------------------------------------------------------------------------------------------


def _run_names(dirs: list[Path]) -> list[str]:
    names = [d.name for d in dirs]
    return [f"{d.parent.name}/{d.name}" if names.count(d.name) > 1 else d.name for d in dirs]


def cmd_energy(args: argparse.Namespace) -> int:
    from sbmvtrack.data.datasets.base import AnnotationError, DatasetLayoutError

    if (args.dataset is None) != (args.root is None):
        print("error: --dataset and --root go together", file=sys.stderr)
        return 2
    from sbmvtrack.preflight import check_output_dir, check_output_file

    if args.plots:
        check_output_dir(args.plots, "--plots")
    if getattr(args, "output", None):
        check_output_file(args.output, "--output")
    dirs = [Path(p).resolve() for p in args.results]
    try:
        runs = [analyze_run(d, n) for d, n in zip(dirs, _run_names(dirs), strict=True)]
        for run in runs:
            add_accuracy(run, args.dataset, args.root, getattr(args, "convention", "ostrack"))
    except (EnergyReportError, ResultFileError, DatasetLayoutError, AnnotationError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.plots:
        written = write_plots(runs, args.plots, getattr(args, "paper_points", False))
        if not any(p.name.startswith("power_accuracy") for p in written):
            print("note: no power-accuracy plot (no run has an accuracy: pass --dataset and --root)",
                  file=sys.stderr)
        print(f"wrote {len(written)} plots to {args.plots}", file=sys.stderr)
    if getattr(args, "output", None):
        write_json(args.output, report_json(runs))
    if args.json:
        print(json.dumps(report_json(runs)))
    else:
        print(format_report(runs))
    return 0
