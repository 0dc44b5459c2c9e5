"""CPU speed of the three configs: model-only and end-to-end tracking FPS, batch 1. Prints one JSON object.

- model-only: ``sbmvtrack.profile.profile_model`` (one forward pass on the fixed probe input, after
  warm-up); ``model_fps`` = 1000 / median ms, as ``sbmvtrack profile`` reports it.
- end-to-end: ``sbmvtrack.tracking.speed.tracking_latency`` (``OnlineTracker.track`` per 1280x720
  frame: crop + forward + decode); ``tracking_fps`` = 1000 / mean ms (throughput over a clip).

Weights are seeded random init: PyTorch runs the spiking layers as dense tensors, so the time does
not depend on the weights or on the firing rates (the energy figures do; they are left out here).

    python benchmarks/bench_speed.py [--runs 20] [--threads N] [--configs sbmvtrack sbmvtrack_s ...]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from sbmvtrack.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch

from sbmvtrack.config import load_config
from sbmvtrack.models import build_model
from sbmvtrack.profile import hardware_stamp, profile_model
from sbmvtrack.tracking.speed import tracking_latency

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
CONFIGS = ("sbmvtrack", "sbmvtrack_s", "sbmvtrack_tiny")


def bench_config(name: str, runs: int) -> dict:
    cfg = load_config(CONFIG_DIR / f"{name}.yaml")
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    prof = profile_model(cfg, model, runs=runs, device="cpu")
    track = tracking_latency(cfg, model, frames=runs, device="cpu")
    return {
        "params_m": prof["params_total"] / 1e6,
        "gmacs_per_frame": prof["macs_total"] / 1e9,
        "input": {"template": cfg.model.template_size, "search": cfg.model.search_size},
        "model_latency_ms": prof["model_latency"],
        "model_fps": prof["model_fps"],
        "tracking_latency_ms": track["tracking_latency"],
        "tracking_fps": track["tracking_fps"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="timed calls per figure (after 3 warm-up calls)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--configs", nargs="*", default=list(CONFIGS))
    args = parser.parse_args()
    apply_policy(args.threads)
    load_before = os.getloadavg()[0]
    results = {name: bench_config(name, args.runs) for name in args.configs}
    print(json.dumps({
        "benchmark": "speed",
        "weights": "seeded random init (speed does not depend on the weight values: spiking layers run dense)",
        "batch": 1,
        "model_fps_definition": "1000 / median model-only forward ms",
        "tracking_fps_definition": "1000 / mean OnlineTracker.track ms (crop + forward + decode), 1280x720 frames",
        "hardware": hardware_stamp(torch.device("cpu")),
        "cpu_count": os.cpu_count(),
        "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},  # other work on the machine
        "results": results,
    }, indent=1))


if __name__ == "__main__":
    main()
