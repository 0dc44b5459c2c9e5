"""`sbmvtrack energy`'s text forms: the JSON report and the human-readable table.

The rates and estimates are those of :mod:`sbmvtrack.analysis.energy_analysis`.
"""

from __future__ import annotations

import math

from sbmvtrack.analysis.energy_analysis import RunEnergy
from sbmvtrack.energy.formula import FORMULA, average_firing_rate

RATE_SCALE = ("normalized 0..1: r = mean(S), S in {0, 1/D, ..., 1} (SpikeTrack's hooks report D*r, 0..D); "
              "averaged over the tracked frames of each sequence, then over sequences with equal weight")
TEMPLATE_ACCOUNTING = (
    "RPM puts Z1, Z2 and the search region on one canvas, so every tracked frame's single forward pass "
    "already includes both templates (the layer-table MACs and the recorded rates cover the whole canvas; "
    "the head runs on the search tokens only); "
    "a template update is a crop of the current frame with no extra forward pass (0 MACs); the first frame "
    "only builds the templates (no forward pass), so energy is per tracked frame")


def _finite(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else value


def run_to_json(run: RunEnergy) -> dict:
    est, cfg = run.estimate, run.config
    per_seq = {}
    for s in run.sequences:
        e = run.sequence_estimate(s)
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
