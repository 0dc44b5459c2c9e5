"""What `sbmvtrack profile` reports: parameters, MACs by stage, per-layer firing rates and energy, and CPU latency.

Firing rates come from one forward pass on a fixed, seeded probe input (a smooth textured scene with a
target in the middle, crops as the tracker makes them). With a trained checkpoint they are that model's
rates on the probe; benchmark-averaged rates come from `sbmvtrack energy` over a test run.
"""

from __future__ import annotations

import torch
from torch import nn

from sbmvtrack.energy.accounting import SpikeRecorder, layer_table, stage_of
from sbmvtrack.energy.formula import average_firing_rate, estimate_for_config
from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.runtime import ThreadPolicy
from sbmvtrack.foundation.timing import hardware_stamp, measure_latency, probe_inputs
from sbmvtrack.tracking.speed import format_threads_choice


def stage_firing_rates(rates: dict[str, float]) -> dict[str, float]:
    """Mean normalized firing rate of the neurons of each stage (stage1..stage5, head)."""
    groups: dict[str, list[float]] = {}
    for name, rate in rates.items():
        groups.setdefault(stage_of(name), []).append(rate)
    return {stage: sum(v) / len(v) for stage, v in groups.items()}


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def profile_model(cfg: Config, model: nn.Module, runs: int = 10, device: str = "cpu",
                  policy: ThreadPolicy | None = None) -> dict:
    dev = torch.device(device)
    model = model.to(dev).eval()
    table = layer_table(model)
    z1, z2, x = (t.to(dev) for t in probe_inputs(cfg))
    with torch.no_grad(), SpikeRecorder(model) as rec:
        model(z1, z2, x)
    rates = rec.rates()
    est = estimate_for_config(table, rates, cfg)
    by_stage: dict[str, int] = {}
    for row in table:
        by_stage[stage_of(row.name)] = by_stage.get(stage_of(row.name), 0) + row.macs
    sync = torch.cuda.synchronize if dev.type == "cuda" else None
    with torch.no_grad():
        latency = measure_latency(lambda: model(z1, z2, x), runs, sync=sync) if runs > 0 else {}
    return {
        "config": cfg.name,
        "params_total": count_parameters(model),
        "params_backbone": count_parameters(model.backbone),
        "params_head": count_parameters(model.head),
        "params_embeddings": count_parameters(model.rpm),
        "macs_total": est.macs_total,
        "macs_by_stage": by_stage,
        "energy_mj": est.energy_mj,
        "energy_mac_mj": est.mac_energy_mj,
        "energy_ac_mj": est.ac_energy_mj,
        "dense_ann_mj": est.dense_ann_mj,
        "energy_formula": est.formula,
        "e_mac_pj": est.e_mac_pj,
        "e_ac_pj": est.e_ac_pj,
        "avg_firing_rate": average_firing_rate(rates),
        "stage_firing_rates": stage_firing_rates(rates),
        "firing_rate_scale": "normalized 0..1 (mean of S = spikes / D)",
        "layers": [{"name": l.name, "fed_by": l.fed_by, "macs": l.macs, "firing_rate": l.firing_rate,
                    "energy_mj": l.energy_mj} for l in est.layers],
        "neuron_rates": rates,
        "model_latency": latency,
        "model_fps": 1e3 / latency["median_ms"] if latency else None,
        "hardware": hardware_stamp(dev, policy),
    }


def format_profile(report: dict) -> str:
    """The human-readable form of :func:`profile_model`'s report (with the speed keys the command adds)."""
    hw = report["hardware"]
    lines = [f"config {report['config']}: {report['params_total'] / 1e6:.3f}M parameters "
             f"(backbone {report['params_backbone'] / 1e6:.3f}M, head {report['params_head'] / 1e6:.3f}M, "
             f"embeddings {report['params_embeddings'] / 1e6:.3f}M)",
             f"MACs per frame: {report['macs_total'] / 1e9:.3f} G"]
    lines += [f"  {stage:8s} {macs / 1e9:8.4f} G" for stage, macs in report["macs_by_stage"].items()]
    lines.append(f"energy: {report['energy_mj']:.3f} mJ/frame ({report['energy_formula']}, "
                 f"E_MAC={report['e_mac_pj']} pJ, E_AC={report['e_ac_pj']} pJ); dense ANN equivalent "
                 f"{report['dense_ann_mj']:.3f} mJ")
    lines.append(f"avg firing rate (normalized 0..1, probe input): {report['avg_firing_rate']:.4f}")
    if report.get("model_latency"):
        lat = report["model_latency"]
        lines.append(f"model-only latency on {hw['device']} ({hw['threads']} threads): median "
                     f"{lat['median_ms']:.2f} ms, mean {lat['mean_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms "
                     f"({report['model_fps']:.1f} FPS)")
    lines.append(f"threads: {hw['thread_policy_text']}")
    if report.get("threads_choice"):
        lines.append(f"threads in force: {format_threads_choice(report['threads_choice'])}")
    if "tracking_latency" in report:
        lat = report["tracking_latency"]
        lines.append(f"end-to-end tracking (crop + forward + decode, batch 1): mean {lat['mean_ms']:.2f} ms, "
                     f"median {lat['median_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms ({report['tracking_fps']:.1f} FPS)")
    return "\n".join(lines)
