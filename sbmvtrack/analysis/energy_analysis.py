"""Energy analysis of `sbmvtrack test` result folders: reading them, averaging the rates, the estimates.

Input: the folder that :mod:`sbmvtrack.evaluation.runner` writes, i.e. ``run_info.json`` (config,
``neuron_levels`` D, ``timesteps`` T and the layer table) and one ``<seq>_rates.json`` per finished
sequence (the neuron's normalized rate averaged over that sequence's tracked frames).

What is reported, per dataset and per run:

- **Firing rates.** Each NI-LIF neuron's rate is averaged over the frames of each sequence (done by
  the runner), then over the sequences with equal weight (done here). Per-layer rates are the rate
  of the neuron that feeds each synaptic layer. The **Avg SFR** is the plain mean of the per-neuron
  rates. Scale: normalized 0..1, r = mean(S) where S in {0, 1/D, ..., 1}; SpikeTrack's hooks report
  D * r (0..D), which is printed beside it.
- **Energy.** :data:`sbmvtrack.energy.formula.FORMULA` via :func:`sbmvtrack.energy.formula.estimate_energy`, with the
  constants of the run's config. E is linear in
  the rates, so E of the sequence-averaged rates equals the equal-weight mean of per-sequence E.
- **Baseline.** The dense ANN-equivalent: every MAC of the same network at E_MAC.
- **Accuracy** (optional): the success AUC of the same sequences, from
  :mod:`sbmvtrack.analysis.report`, for the power-accuracy plot (paper Fig. 1 style).

How the templates are counted (checked against ``models/sbmvtrack.py`` and ``tracking/online.py``):
RPM pastes Z1, Z2 and X into one canvas, so the single forward pass of every tracked frame already
processes both templates; the layer table's MACs and the recorded rates both come from that canvas
pass. A template update is a crop of the current frame (no forward pass, 0 MACs). The first frame
of a sequence only builds the templates (a crop, no forward pass), so "per frame" means per tracked
frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sbmvtrack.analysis.scoring import UAV_TAG_DATASETS, evaluate_results_dir
from sbmvtrack.energy.accounting import LayerCost
from sbmvtrack.energy.formula import EnergyEstimate, average_firing_rate, estimate_energy
from sbmvtrack.evaluation.results import (
    RATES_SUFFIX,
    RUN_INFO,
    ResultFileError,
    is_finished,
    read_json,
    result_stem,
)
from sbmvtrack.foundation.config.loading import config_from_tree
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.errors import ConfigError, SbmvtrackError

# Paper Table 1 (success AUC %, power mJ): reference points only, never measured here.
PAPER_SUCCESS = {
    "SBMVTrack": {"uavtrack112": 70.1, "uavdt": 64.8, "visdrone2018": 70.0, "uav123": 68.0},
    "SBMVTrack-S": {"uavtrack112": 70.1, "uavdt": 63.8, "visdrone2018": 66.5, "uav123": 66.6},
    "SpikeTrack": {"uavtrack112": 69.2, "uavdt": 56.3, "visdrone2018": 60.3, "uav123": 67.5},
}
PAPER_POWER_MJ = {"SBMVTrack": 4.4, "SBMVTrack-S": 2.5, "SpikeTrack": 8.1}


class EnergyReportError(SbmvtrackError, ValueError):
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

    def sequence_estimate(self, seq: SequenceRates) -> EnergyEstimate:
        """The estimate of one sequence's rates, with this run's constants."""
        est = self.estimate
        return estimate_energy(self.table, seq.rates, est.e_mac_pj, est.e_ac_pj, est.levels, est.timesteps)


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
        cfg = config_from_tree(_require(info, "config", dict, info_path), f"{info_path} (config)")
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


def paper_points(dataset: str) -> list[tuple[str, float, float]]:
    """(label, mJ, success AUC %) of the paper's table for ``dataset``; empty when it has none."""
    return [(f"{name} (paper)", PAPER_POWER_MJ[name], table[dataset])
            for name, table in PAPER_SUCCESS.items() if dataset in table]
