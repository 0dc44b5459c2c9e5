"""Model-only forward latency at batch 1 on CPU, and the achieved GFLOP/s beside the fp32 matmul peak.

Prints one JSON object. GFLOP/s = 2 * dense MACs / median time (integer-mode forward, fp32).
The matmul peak is measured in the same run on the same machine (square fp32 matmuls).
Usage: python benchmarks/bench_model.py [--runs 20] [--threads N]
"""

from __future__ import annotations

import argparse
import json

from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch

from sbmvtrack.energy.accounting import layer_table
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.timing import hardware_stamp, matmul_peak_gflops, measure_latency, probe_inputs
from sbmvtrack.models import build_model


def bench_config(path: str, runs: int) -> dict:
    cfg = load_config(path)
    model = build_model(cfg.model).eval()
    macs = sum(row.macs for row in layer_table(model))
    z1, z2, x = probe_inputs(cfg)
    with torch.no_grad():
        lat = measure_latency(lambda: model(z1, z2, x), runs=runs, warmup=3)
    return {"config": cfg.name, "macs": macs, "latency_ms": lat, "fps": 1e3 / lat["median_ms"],
            "achieved_gflops": 2 * macs / (lat["median_ms"] / 1e3) / 1e9}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--configs", nargs="*", default=["configs/sbmvtrack.yaml", "configs/sbmvtrack_s.yaml"])
    args = parser.parse_args()
    apply_policy(args.threads)
    results = [bench_config(c, args.runs) for c in args.configs]
    peak = matmul_peak_gflops()
    for r in results:
        r["fraction_of_matmul_peak"] = r["achieved_gflops"] / peak
    print(json.dumps({"benchmark": "model_forward_cpu", "batch": 1, "dtype": "float32",
                      "matmul_peak_gflops_fp32": peak, "results": results,
                      "hardware": hardware_stamp(torch.device("cpu"))}, indent=2))


if __name__ == "__main__":
    main()
