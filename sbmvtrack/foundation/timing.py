"""Timing helpers shared by `sbmvtrack profile`, the backend comparison and the benchmarks.

The fixed probe input (a seeded scene, crops as the tracker makes them), wall-clock latency statistics
(mean, median, p95 and the FPS each gives), round-robin timing of several callables, the fp32 matmul
peak, and the host stamp every report and benchmark records (with the thread policy for a timing).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Mapping
from typing import TypeVar

import numpy as np
import torch

from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.runtime import ThreadPolicy, current_policy

K = TypeVar("K")  # a timed entry's key


def probe_inputs(cfg: Config, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Deterministic ImageNet-normalized (z1, z2, x) for rate measurement and timing."""
    rng = np.random.default_rng(seed)

    def scene(size: int) -> torch.Tensor:
        coarse = rng.normal(0, 1, (3, max(2, size // 16), max(2, size // 16))).astype(np.float32)
        img = torch.nn.functional.interpolate(torch.from_numpy(coarse)[None], size=(size, size), mode="bilinear",
                                              align_corners=False)[0]
        c, r = size // 2, max(2, size // 8)
        img[:, c - r : c + r, c - r : c + r] += 1.5
        return img[None]

    t, s = cfg.model.template_size, cfg.model.search_size
    return scene(t), scene(t), scene(s)


def latency_stats(times_ms: list[float]) -> dict[str, float]:
    """Mean, median, p95 of per-call milliseconds, and the FPS each of them gives (1000 / ms)."""
    ordered = sorted(times_ms)
    p95 = ordered[min(len(ordered) - 1, int(round(0.95 * (len(ordered) - 1))))]
    stats = {"mean_ms": float(np.mean(ordered)), "median_ms": float(np.median(ordered)), "p95_ms": p95,
             "runs": len(ordered)}
    stats.update({f"fps_{k}": 1e3 / stats[f"{k}_ms"] for k in ("mean", "median", "p95")})
    return stats


def matmul_peak_gflops(n: int = 2048, runs: int = 10) -> float:
    """Best-of-``runs`` fp32 GFLOP/s of an n x n matmul: the ceiling a dense fp32 forward can reach here."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best / 1e9


def interleaved(calls: Mapping[K, Callable[[], object]], runs: int, warmup: int,
                before: Callable[[K], object] | None = None, budget_s: float | None = None) -> dict[K, list[float]]:
    """Round-robin timing, the one timing loop of the package: each round calls every entry once, so load
    drift hits all entries alike. ``before(key)`` runs ahead of each call, untimed (e.g. setting that
    entry's thread count); with ``budget_s`` the rounds stop after the third once that much time is spent
    (warm-up excluded)."""
    def call(key: K, fn: Callable[[], object]) -> float:
        if before is not None:
            before(key)
        t0 = time.perf_counter()
        fn()
        return (time.perf_counter() - t0) * 1e3

    for _ in range(warmup):
        for key, fn in calls.items():
            call(key, fn)
    times: dict[K, list[float]] = {k: [] for k in calls}
    start = time.perf_counter()
    for r in range(runs):
        for key, fn in calls.items():
            times[key].append(call(key, fn))
        if budget_s is not None and r >= 2 and time.perf_counter() - start > budget_s:
            break
    return times


def measure_latency(fn: Callable[[], object], runs: int, warmup: int = 3,
                    sync: Callable[[], None] | None = None) -> dict[str, float]:
    """Median, mean and p95 wall time (ms) of ``fn()`` after ``warmup`` calls; ``sync`` brackets each call
    (``torch.cuda.synchronize`` on CUDA)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        if sync:
            sync()
        t0 = time.perf_counter()
        fn()
        if sync:
            sync()
        times.append((time.perf_counter() - t0) * 1e3)
    stats = latency_stats(times)
    return {key: stats[key] for key in ("median_ms", "mean_ms", "p95_ms", "runs")}


# The CPU features that decide which kernels torch, oneDNN, OpenCV and numpy dispatch to, as /proc/cpuinfo
# spells them (x86 "flags", Arm "Features"): two hosts that differ here may compute different floats.
ISA_FLAGS = ("sse4_2", "avx", "avx2", "fma", "f16c", "avx_vnni", "avx512f", "avx512bw", "avx512vl", "avx512_vnni",
             "avx512_bf16", "avx512_fp16", "amx_tile", "amx_bf16", "amx_int8", "asimd", "sve")
# Environment variables that lower or pin those dispatch levels (recorded when set: they change the floats).
DISPATCH_VARS = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS",
                 "MKL_CBWR", "OPENBLAS_CORETYPE", "OPENCV_CPU_DISABLE", "OPENCV_IPP", "NPY_DISABLE_CPU_FEATURES")


def _cpuinfo_field(*keys: str) -> str | None:
    """The first /proc/cpuinfo line's value whose key is one of ``keys``; None without one (not Linux)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                key, sep, value = line.partition(":")
                if sep and key.strip() in keys:
                    return value.strip()
    except OSError:
        pass
    return None


def cpu_model() -> str:
    """The CPU's model name: /proc/cpuinfo's 'model name' (``platform.processor()`` is empty on Linux)."""
    return _cpuinfo_field("model name") or platform.processor() or platform.machine()


def cpu_flags() -> set[str]:
    """Every feature flag /proc/cpuinfo lists for the first CPU; empty where there is none."""
    return set((_cpuinfo_field("flags", "Features") or "").split())


def host_stamp(seed: int | None = None) -> dict:
    """What a result's floats may depend on besides the code and the data: the CPU model, its dispatch-relevant
    ISA flags, torch's vectorization level, the dispatch variables set, the torch, OpenCV, numpy and Python
    versions, and the ``seed`` of the run. The one host record of every report and benchmark."""
    import cv2  # here, not at the top: timing's other users never load OpenCV

    return {"cpu": cpu_model(), "machine": platform.machine(), **kernel_stamp(),
            "torch": torch.__version__, "opencv": cv2.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "seed": seed}


def kernel_stamp() -> dict:
    """What picks the kernels a result's floats come from: the dispatch-relevant ISA flags, torch's
    vectorization level and the dispatch variables set. The same code, data and seed on other kernels
    give other weights, and other tracks: a last-bit difference flips a spike (docs/model_card.md)."""
    flags = cpu_flags()
    return {"isa_flags": [f for f in ISA_FLAGS if f in flags],
            "cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "dispatch_env": {k: os.environ[k] for k in DISPATCH_VARS if k in os.environ}}


def hardware_stamp(device: torch.device, policy: ThreadPolicy | None = None, seed: int | None = None) -> dict:
    """:func:`host_stamp`, with the threads, the device (and GPU) and the thread policy of a timing."""
    policy = policy or current_policy()
    stamp = {**host_stamp(seed), "threads": torch.get_num_threads(), "device": str(device),
             "thread_policy": policy.to_dict(), "thread_policy_text": policy.describe()}
    if device.type == "cuda":
        stamp["gpu"] = torch.cuda.get_device_name(device)
    return stamp
