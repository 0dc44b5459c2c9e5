"""`sbmvtrack profile`: parameters, MACs by stage, per-layer firing rates and energy, and CPU latency.

Firing rates come from one forward pass on a fixed, seeded probe input (a smooth textured scene with a
target in the middle, crops as the tracker makes them). With a trained checkpoint they are that model's
rates on the probe; benchmark-averaged rates come from `sbmvtrack energy` over a test run.
"""

from __future__ import annotations

import json
import sys
from dataclasses import asdict

import torch
from torch import nn

from .accounting import SpikeRecorder, layer_table, stage_of
from .config.loading import load_config
from .config.schema import Config
from .energy import average_firing_rate, estimate_energy
from .models import build_model, firing_init
from .runtime import ThreadPolicy, apply_policy
from .timing import hardware_stamp, measure_latency, probe_inputs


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
    est = estimate_energy(table, rates, cfg.energy.e_mac_pj, cfg.energy.e_ac_pj, cfg.model.neuron_levels,
                          cfg.model.timesteps)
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


def _print_human(report: dict) -> None:
    print(f"config {report['config']}: {report['params_total'] / 1e6:.3f}M parameters "
          f"(backbone {report['params_backbone'] / 1e6:.3f}M, head {report['params_head'] / 1e6:.3f}M, "
          f"embeddings {report['params_embeddings'] / 1e6:.3f}M)")
    print(f"MACs per frame: {report['macs_total'] / 1e9:.3f} G")
    for stage, macs in report["macs_by_stage"].items():
        print(f"  {stage:8s} {macs / 1e9:8.4f} G")
    print(f"energy: {report['energy_mj']:.3f} mJ/frame ({report['energy_formula']}, E_MAC={report['e_mac_pj']} pJ,"
          f" E_AC={report['e_ac_pj']} pJ); dense ANN equivalent {report['dense_ann_mj']:.3f} mJ")
    print(f"avg firing rate (normalized 0..1, probe input): {report['avg_firing_rate']:.4f}")
    if report.get("model_latency"):
        lat = report["model_latency"]
        print(f"model-only latency on {report['hardware']['device']} ({report['hardware']['threads']} threads): "
              f"median {lat['median_ms']:.2f} ms, mean {lat['mean_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms "
              f"({report['model_fps']:.1f} FPS)")
    print(f"threads: {report['hardware']['thread_policy_text']}")
    if report.get("threads_choice"):
        from .tracking.speed import format_threads_choice

        print(f"threads in force: {format_threads_choice(report['threads_choice'])}")
    if "tracking_latency" in report:
        lat = report["tracking_latency"]
        print(f"end-to-end tracking (crop + forward + decode, batch 1): mean {lat['mean_ms']:.2f} ms, "
                  f"median {lat['median_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms ({report['tracking_fps']:.1f} FPS)")


def cmd_profile(args) -> int:
    from .preflight import check_device

    check_device(args.device)  # errors reach the command line's error boundary
    policy = getattr(args, "thread_policy", None) or apply_policy(args.threads)  # set at the CLI entry
    if args.checkpoint:
        from .checkpoint import load_inference_model

        model, cfg = load_inference_model(args.checkpoint, load_config(args.config, args.set))
    else:
        cfg = load_config(args.config, args.set)
        with torch.random.fork_rng():  # the random init is the config's seed's, so the report repeats
            torch.manual_seed(cfg.train.seed)
            model = build_model(cfg.model)
        if firing_init.applies(cfg.model):  # a random-init model, as training would start it
            firing_init.init_firing_band(model, probe_inputs(cfg, seed=1))
    frames = getattr(args, "tracking_frames", 0)
    frames = args.runs if frames is None else frames  # default: as cheap as the model-only timing
    report = profile_model(cfg, model, runs=0, device=args.device, policy=policy)
    from .tracking.backends import BackendError
    from .tracking.speed import backend_label, compare_backends, format_comparison

    backends = getattr(args, "backend", None) or ["eager"]
    precision = getattr(args, "precision", "fp32")
    if args.runs > 0 or frames > 0:
        try:
            speed = compare_backends(cfg, model, backends, args.runs, frames, precision, args.device)
        except BackendError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        # Top-level model_fps / tracking_fps: the first backend named (each backend has its own below).
        first = speed["backends"][backend_label(backends[0], precision)]
        for key in ("model_latency", "model_fps", "tracking_latency", "tracking_fps"):
            if key in first:
                report[key] = first[key]
        report["speed"] = speed
        report["threads_choice"] = speed["threads_choice"]
        report["hardware"]["threads"] = speed["threads"]  # after a measured choice, the count it runs at
    if args.json:
        print(json.dumps(report, default=_json_default))
    else:
        _print_human(report)
        if "speed" in report:
            print(format_comparison(report["speed"]))
    return 0


def _json_default(obj):
    if hasattr(obj, "__dataclass_fields__"):
        return asdict(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")
