"""CPU speed of every inference mode this host runs, the ViT-tiny anchor and the measured peaks, side by
side in one run: model-only and end-to-end FPS, batch 1. Prints JSON.

For every config (default SBMVTrack-S and SBMVTrack), in one round-robin loop
(``sbmvtrack.tracking.speed.compare_backends``, so that load drift hits all alike):

- the unfused eager fp32 graph (the training graph, the baseline);
- every exact fp32 backend of ``sbmvtrack.tracking.backends`` (eager, compile, onnxruntime; fused);
- bf16 (eager, compile) where the host accepts it; where it refuses, the refusal and its measured times;
- the ViT-tiny one-stream ANN anchor of ``bench_anchor.py`` in fp32 and bf16, on the same crops and
  frames through the same tracker.

Figures: model-only, one forward on the fixed probe input (``model_fps`` = 1000 / median ms); end to
end, ``OnlineTracker.track`` per 1280x720 frame (crop + forward + decode + template update), rates
off (``tracking_fps`` = 1000 / mean ms); compile / export seconds apart (``setup_s``); achieved
GFLOP/s (2 x dense MACs / median model ms) against the measured fp32 matmul peak; the fastest exact
backend (what ``--backend auto`` measures); a per-op profile of the fused eager network (what bounds
the exact path) with the bound that skipping the zero spikes could buy at most. Host: CPU model,
flags, torch CPU capability, threads, load average, all in the JSON.

Weights are seeded random init: the spiking layers run as dense tensors, so the time does not depend
on the weights or on the firing rates.

    python benchmarks/bench_speed.py --threads 2 [--runs 20] [--configs sbmvtrack_s sbmvtrack]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy

if __name__ == "__main__":
    set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_anchor import build_anchors  # noqa: E402 - the benchmarks folder is not a package
from bench_anchor import macs as anchor_macs  # noqa: E402

from sbmvtrack.energy.accounting import layer_table  # noqa: E402
from sbmvtrack.foundation.config.loading import load_config  # noqa: E402
from sbmvtrack.foundation.timing import hardware_stamp, matmul_peak_gflops, probe_inputs  # noqa: E402
from sbmvtrack.models import build_model  # noqa: E402
from sbmvtrack.tracking.backends import BackendError, bf16_hardware, build_backend, cpu_flags  # noqa: E402
from sbmvtrack.tracking.speed import BASELINE, compare_backends  # noqa: E402

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
CONFIGS = ("sbmvtrack_s", "sbmvtrack")
EXACT = ["eager", "compile", "onnxruntime"]
SPARSITY = 0.8  # the share of zero spikes the question assumes (about 80 %)
FLAG_PREFIXES = ("avx512", "amx", "avx2", "fma", "avx_vnni", "f16c")


def op_profile(model: torch.nn.Module, inputs, runs: int = 3, top: int = 10) -> list[dict]:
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


def peak_gflops(dtype: torch.dtype, n: int = 1024, runs: int = 10) -> float:
    """Best-of-``runs`` GFLOP/s of an n x n matmul in ``dtype`` (int8: torch._int_mm, int32 accumulation)."""
    if dtype == torch.int8:
        a = torch.randint(-128, 128, (n, n), dtype=torch.int8)
        b = torch.randint(-128, 128, (n, n), dtype=torch.int8)

        def mm():
            return torch._int_mm(a, b)
    else:
        a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)

        def mm():
            return a @ b
    for _ in range(2):
        mm()
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        mm()
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best / 1e9


def timed_apart(model: torch.nn.Module, inputs, calls: int = 2) -> dict:
    """Model-only ms of a few calls after one warm-up (for a mode too slow for the round-robin loop)."""
    with torch.inference_mode():
        model(*inputs)
        times = []
        for _ in range(calls):
            t0 = time.perf_counter()
            model(*inputs)
            times.append((time.perf_counter() - t0) * 1e3)
    return {"model_ms": times, "model_fps": 1e3 / min(times),
            "note": f"timed apart ({calls} calls after a warm-up), not in the round-robin loop: this CPU has no "
                    "bf16 matrix instructions"}


def sparsity_bound(model: torch.nn.Module, profile: list[dict]) -> dict:
    """What skipping zero spikes could buy at most: the spike-fed layers' share of the MACs times the
    convolution / GEMM share of the time, the zero share of the spikes removed for free (Amdahl)."""
    table = layer_table(model)
    total = sum(r.macs for r in table) or 1
    spike_fed = sum(r.macs for r in table if r.fed_by is not None) / total
    dense_ops = ("conv", "addmm", "mm", "bmm", "mkldnn")
    dense_share = sum(r["share"] for r in profile if any(k in r["op"] for k in dense_ops))
    saved = dense_share * spike_fed * SPARSITY
    return {"spike_fed_mac_share": spike_fed, "dense_op_time_share_top_ops": dense_share, "zero_share": SPARSITY,
            "max_speedup_if_zeros_were_free": 1 / (1 - saved),
            "note": "an upper bound: unstructured 80 % sparsity at batch 1 does not run faster than dense in "
                    "the CPU kernels measured here (oneDNN, ONNX Runtime); it needs a structured-sparse kernel"}


def bench_config(name: str, runs: int) -> dict:
    cfg = load_config(CONFIG_DIR / f"{name}.yaml")
    torch.manual_seed(0)
    model = build_model(cfg.model).eval()
    macs = sum(r.macs for r in layer_table(model))
    extra: dict[str, torch.nn.Module] = {}
    bf16: dict[str, object] = {}
    for backend in ("eager", "compile"):
        try:
            extra[f"{backend}-bf16"] = build_backend(model, backend, "bf16")
            bf16[backend] = extra[f"{backend}-bf16"].precision_check
        except BackendError as err:
            bf16[backend] = {"refused": str(err)}
            break  # the same check refuses compile for the same reason; not timed twice
    anchors = build_anchors()
    anchor_apart = {}
    if (cfg.model.template_size, cfg.model.search_size) == (128, 256):  # the anchor's crops
        extra["vit-tiny anchor fp32"] = anchors["vit-tiny anchor fp32"]
        if bf16_hardware():
            extra["vit-tiny anchor bf16"] = anchors["vit-tiny anchor bf16"]
        else:  # emulated bf16 is an order of magnitude slower: a few calls apart, not the whole loop
            anchor_apart["vit-tiny anchor bf16"] = timed_apart(anchors["vit-tiny anchor bf16"], probe_inputs(cfg))
    report = compare_backends(cfg, model, EXACT, runs, runs, extra=extra)
    report["timed_apart"] = anchor_apart
    for label, row in report["backends"].items():
        m = anchor_macs(anchors["vit-tiny anchor fp32"]) if label.startswith("vit-tiny") else macs
        if "model_latency" in row:
            row["achieved_gflops"] = 2 * m / (row["model_latency"]["median_ms"] / 1e3) / 1e9
            row["fraction_of_fp32_matmul_peak"] = row["achieved_gflops"] / report["matmul_peak_gflops_fp32"]
    exact = {k: report["backends"][k] for k in EXACT}
    inputs = probe_inputs(cfg)
    fused_profile = op_profile(build_backend(model, "eager"), inputs)
    return {
        "input": {"template": cfg.model.template_size, "search": cfg.model.search_size},
        "macs": macs,
        "dense_fp32_fps_at_matmul_peak": report["matmul_peak_gflops_fp32"] * 1e9 / (2 * macs),
        "fastest_exact_model": max(exact, key=lambda k: exact[k].get("model_fps", 0.0)),
        "fastest_exact_end_to_end": max(exact, key=lambda k: exact[k].get("tracking_fps", 0.0)),
        "bf16": bf16,
        "speed": report,
        "op_profile": {f"{BASELINE} fp32": op_profile(build_backend(model, "eager", fuse=False), inputs),
                       "eager fused fp32": fused_profile},
        "sparsity_bound": sparsity_bound(model, fused_profile),
    }


def host() -> dict:
    flags = cpu_flags()
    import onnxruntime

    return {"hardware": hardware_stamp(torch.device("cpu"), seed=0),  # the weights' seed (torch.manual_seed(0))
            "cpu_flags": sorted(f for f in flags if f.startswith(FLAG_PREFIXES)),
            "bf16_hardware": bf16_hardware(),
            "int8_hardware": [n for f, n in (("amx_int8", "AMX-INT8"), ("avx512_vnni", "AVX512-VNNI"),
                                             ("avx_vnni", "AVX-VNNI")) if f in flags],
            "cpu_count": os.cpu_count(), "onnxruntime": onnxruntime.__version__}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="timed calls per figure (after 3 warm-up calls)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: measured, 1 against all cores, by the first backend)")
    parser.add_argument("--configs", nargs="*", default=list(CONFIGS))
    args = parser.parse_args()
    policy = apply_policy(args.threads)
    load_before = os.getloadavg()[0]
    # One thread count for every row: without --threads, measured now on the first config's fused fp32
    # network (as `sbmvtrack track` would), before any bf16 build could measure it on emulated bf16.
    first = load_config(CONFIG_DIR / f"{args.configs[0]}.yaml")
    torch.manual_seed(0)
    threads_choice = build_backend(build_model(first.model).eval(), "eager", policy=policy).threads_choice
    results = {name: bench_config(name, args.runs) for name in args.configs}
    # 512 and 3 runs for bf16 / int8: without their instructions one 1024 matmul takes seconds
    peaks = {"fp32_matmul_gflops": matmul_peak_gflops(), "bf16_matmul_gflops": peak_gflops(torch.bfloat16, 512, 3),
             "int8_matmul_gops": peak_gflops(torch.int8, 512, 3),
             "note": "best of square matmuls (fp32 2048 x 10, bf16 / int8 512 x 3; int8: torch._int_mm) on the "
                     "run's threads; bf16 and int8 without their matrix instructions run on emulating kernels"}
    print(json.dumps({
        "benchmark": "speed_backends",
        "weights": "seeded random init (speed does not depend on the weight values: spiking layers run dense)",
        "batch": 1,
        "model_fps_definition": "1000 / median model-only forward ms (fps_mean / fps_p95: from mean / p95 ms)",
        "tracking_fps_definition": "1000 / mean OnlineTracker.track ms (crop + forward + decode), 1280x720 frames",
        **host(),
        "threads": torch.get_num_threads(),
        "threads_choice": threads_choice,
        "peaks": peaks,
        "load_average_1min": {"before": load_before, "after": os.getloadavg()[0]},  # other work on the machine
        "results": results,
    }, indent=1))


if __name__ == "__main__":
    main()
