"""Timing helpers shared by `sbmvtrack profile`, the backend comparison and the benchmarks.

The fixed probe input (a seeded scene, crops as the tracker makes them), wall-clock latency statistics
(mean, median, p95 and the FPS each gives), round-robin timing of several callables, the fp32 matmul
peak, and the hardware / thread-policy stamp every timing is reported with.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable

import numpy as np
import torch

from sbmvtrack.config.schema import Config
from sbmvtrack.runtime import ThreadPolicy, current_policy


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


def interleaved(calls: dict[str, Callable[[], object]], runs: int, warmup: int) -> dict[str, list[float]]:
    """Round-robin timing: each round calls every entry once, so load drift hits all entries alike."""
    for _ in range(warmup):
        for fn in calls.values():
            fn()
    times: dict[str, list[float]] = {k: [] for k in calls}
    for _ in range(runs):
        for name, fn in calls.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) * 1e3)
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


def hardware_stamp(device: torch.device, policy: ThreadPolicy | None = None) -> dict:
    """CPU model, torch and Python versions, threads, device (and GPU) and the thread policy of a timing."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    policy = policy or current_policy()
    stamp = {"cpu": cpu, "torch": torch.__version__, "threads": torch.get_num_threads(), "device": str(device),
             "python": platform.python_version(), "thread_policy": policy.to_dict(),
             "thread_policy_text": policy.describe()}
    if device.type == "cuda":
        stamp["gpu"] = torch.cuda.get_device_name(device)
    return stamp
