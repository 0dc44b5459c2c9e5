"""CPU speed of each inference backend, side by side: model-only and end-to-end FPS, batch 1. Prints JSON.

For every config: the unfused eager fp32 graph (the training graph, the baseline) and each backend of
``sbmvtrack.tracking.backends`` (eager, compile, onnxruntime, all on the fused network; with
``--bf16``, also eager and compile in bf16 where the CPU accepts it), timed round-robin in one process
so that load drift hits all alike (``sbmvtrack.tracking.speed.compare_backends``):

- model-only: one forward pass on the fixed probe input; FPS from the mean, median and p95 latency
  (``model_fps`` = 1000 / median, as ``sbmvtrack profile`` reports it);
- end-to-end: ``OnlineTracker.track`` per 1280x720 frame (crop + forward + decode + template update),
  rates off; ``tracking_fps`` = 1000 / mean ms (throughput over a clip);
- the compile / export time of each backend apart (``setup_s``), the fp32 matmul peak of the machine,
  each backend's speed-up over the baseline, and a per-op profile of the fused eager network (what
  bounds the speed).

Weights are seeded random init: the spiking layers run as dense tensors, so the time does not depend
on the weights or on the firing rates.

    python benchmarks/bench_speed.py --threads 2 [--runs 20] [--configs sbmvtrack_s sbmvtrack] [--bf16]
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
from sbmvtrack.timing import hardware_stamp, probe_inputs
from sbmvtrack.tracking.backends import BackendError, bf16_hardware, build_backend, cpu_flags
from sbmvtrack.tracking.speed import compare_backends

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
CONFIGS = ("sbmvtrack_s", "sbmvtrack")
BACKENDS = ["eager", "compile", "onnxruntime"]


def op_profile(model: torch.nn.Module, inputs, runs: int = 3, top: int = 8) -> list[dict]:
    """Self CPU time per aten op per forward, largest first (torch.profiler)."""
    with torch.inference_mode():
        model(*inputs)
        with torch.profiler.profile() as prof:
            for _ in range(runs):
                model(*inputs)
    rows = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in rows) or 1.0
    return [{"op": e.key, "ms_per_frame": e.self_cpu_time_total / 1e3 / runs,
             "share": e.self_cpu_time_total / total} for e in rows[:top]]


def bench_config(name: str, runs: int, bf16: bool) -> dict:
    cfg = load_config(CONFIG_DIR / f"{name}.yaml")
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    result = {"input": {"template": cfg.model.template_size, "search": cfg.model.search_size},
              "fp32": compare_backends(cfg, model, BACKENDS, runs, runs)}
    inputs = probe_inputs(cfg)
    result["op_profile"] = {"eager-unfused fp32": op_profile(build_backend(model, "eager", fuse=False), inputs),
                            "eager fp32": op_profile(build_backend(model, "eager"), inputs)}
    if bf16:
        try:
            result["bf16"] = compare_backends(cfg, model, ["eager", "compile"], runs, runs, precision="bf16")
            result["op_profile"]["eager bf16"] = op_profile(build_backend(model, "eager", "bf16"), inputs)
        except BackendError as err:
            result["bf16"] = {"refused": str(err)}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="timed calls per figure (after 3 warm-up calls)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--configs", nargs="*", default=list(CONFIGS))
    parser.add_argument("--bf16", action="store_true", help="also bf16 (eager, compile) where the CPU accepts it")
    args = parser.parse_args()
    apply_policy(args.threads)
    load_before = os.getloadavg()[0]
    results = {name: bench_config(name, args.runs, args.bf16) for name in args.configs}
    flags = cpu_flags()
    print(json.dumps({
        "benchmark": "speed_backends",
        "weights": "seeded random init (speed does not depend on the weight values: spiking layers run dense)",
        "batch": 1,
        "model_fps_definition": "1000 / median model-only forward ms (fps_mean / fps_p95: from mean / p95 ms)",
        "tracking_fps_definition": "1000 / mean OnlineTracker.track ms (crop + forward + decode), 1280x720 frames",
        "hardware": hardware_stamp(torch.device("cpu")),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu_flags": sorted(f for f in flags if f.startswith(("avx512", "amx", "avx2", "fma"))),
        "bf16_hardware": bf16_hardware(),
        "cpu_count": os.cpu_count(),
        "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},  # other work on the machine
        "results": results,
    }, indent=1))


if __name__ == "__main__":
    main()
