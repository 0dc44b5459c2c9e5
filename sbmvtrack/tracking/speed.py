"""End-to-end tracking latency: crop + forward + decode through :class:`OnlineTracker`, batch 1.

The frames are a fixed, seeded synthetic clip (a textured background with a target drifting across
it, 1280x720 like most UAV benchmarks), made before timing starts so that decoding is not timed.
Every timed call is one ``OnlineTracker.track(frame)``: the search crop, normalization, the forward
pass, the Hann-windowed decoding, mapping the box back, and the template update on its frames
(a crop, every ``update_interval`` frames when the score is high enough). Firing-rate recording is
off, as in a deployed tracker. On CUDA every call is bracketed by ``torch.cuda.synchronize``.

``tracking_fps`` is 1000 / mean latency: frames per second over a whole clip (a throughput, so the
mean and not the median; the median and p95 are reported beside it).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from sbmvtrack.foundation.config.schema import Config
from sbmvtrack.foundation.runtime import ThreadPolicy
from sbmvtrack.foundation.timing import interleaved, latency_stats, matmul_peak_gflops, measure_latency, probe_inputs
from sbmvtrack.tracking.online import OnlineTracker

FRAME_SIZE = (1280, 720)  # width, height
CLIP_FRAMES = 16  # distinct frames, cycled
WARMUP = 3


def synthetic_clip(frames: int = CLIP_FRAMES, size: tuple[int, int] = FRAME_SIZE, seed: int = 0
                   ) -> tuple[list[np.ndarray], np.ndarray]:
    """Seeded RGB frames with a bright square target drifting right and down; returns (frames, init box)."""
    rng = np.random.default_rng(seed)
    w, h = size
    base = rng.integers(0, 256, size=(h // 8, w // 8, 3), dtype=np.uint8)
    background = np.repeat(np.repeat(base, 8, axis=0), 8, axis=1)
    side = max(8, h // 12)
    clip = []
    for i in range(frames):
        frame = background.copy()
        x, y = w // 3 + 3 * i, h // 3 + 2 * i
        frame[y : y + side, x : x + side] = (230, 40, 40)
        clip.append(frame)
    return clip, np.array([w // 3, h // 3, side, side], dtype=np.float64)


def tracking_latency(cfg: Config, model: nn.Module, frames: int, device: str = "cpu") -> dict:
    """``{"tracking_latency": {mean_ms, p95_ms, median_ms, runs}, "tracking_fps": float, ...}``."""
    if frames < 1:
        raise ValueError(f"tracking_latency: frames must be >= 1, got {frames}")
    dev = torch.device(device)
    tracker = OnlineTracker(model, cfg.tracker, cfg.model, device=dev, record_rates=False)
    clip, box = synthetic_clip()
    tracker.init(clip[0], box)
    state = {"i": 0}

    def step() -> None:
        state["i"] += 1
        tracker.track(clip[state["i"] % len(clip)])

    sync = torch.cuda.synchronize if dev.type == "cuda" else None
    latency = measure_latency(step, frames, warmup=WARMUP, sync=sync)
    return {
        "tracking_latency": latency,
        "tracking_fps": 1e3 / latency["mean_ms"],
        "tracking_frame_size": list(FRAME_SIZE),
        "tracking_note": "OnlineTracker.track per frame (crop + forward + decode + template update), batch 1, "
                         f"after {WARMUP} warm-up frames, rate recording off; fps = 1000 / mean_ms",
    }


# ----------------------------------------------------------------------------------------------
# Backends side by side (`sbmvtrack profile --backend ...`, benchmarks/bench_speed.py)
# ----------------------------------------------------------------------------------------------

BASELINE = "eager-unfused"  # the training graph in eager fp32: what every speed-up is relative to


def backend_label(name: str, precision: str) -> str:
    return name if precision == "fp32" else f"{name}-{precision}"


def time_side_by_side(entries: dict[str, tuple[Config, nn.Module]], runs: int, frames: int,
                      device: str = "cpu") -> dict[str, dict]:
    """Model-only and end-to-end latency of networks called like an SBMVTrack network, interleaved.

    ``entries``: label -> (config, network or backend); each runs on its config's probe input
    (model-only) and in an :class:`OnlineTracker` over the same synthetic clip (end to end), one
    call of every entry per round so that load drift hits all alike. Rows: ``model_latency``,
    ``model_fps`` (1000 / median), ``tracking_latency``, ``tracking_fps`` (1000 / mean).
    """
    rows: dict[str, dict] = {label: {} for label in entries}
    if runs > 0:
        inputs = {label: tuple(t.to(device) for t in probe_inputs(cfg)) for label, (cfg, _) in entries.items()}
        calls = {label: (lambda m=m, i=inputs[label]: m(*i)) for label, (_, m) in entries.items()}
        with torch.inference_mode():
            for label, times in interleaved(calls, runs, WARMUP).items():
                stats = latency_stats(times)
                rows[label].update({"model_latency": stats, "model_fps": stats["fps_median"]})
    if frames > 0:
        clip, box = synthetic_clip()
        steps = {}
        for label, (cfg, m) in entries.items():
            tracker = OnlineTracker(m, cfg.tracker, cfg.model, device=device, record_rates=False)
            tracker.init(clip[0], box)
            steps[label] = _clip_stepper(tracker, clip)
        for label, times in interleaved(steps, frames, WARMUP).items():
            stats = latency_stats(times)
            rows[label].update({"tracking_latency": stats, "tracking_fps": stats["fps_mean"]})
    return rows


def compare_backends(cfg: Config, model: nn.Module, backends: list[str], runs: int, frames: int,
                     precision: str = "fp32", device: str = "cpu", extra: dict[str, nn.Module] | None = None,
                     policy: ThreadPolicy | None = None) -> dict:
    """Model-only and end-to-end latency of each backend beside the unfused eager baseline, interleaved.

    Returns ``{"baseline", "matmul_peak_gflops_fp32", "backends": {label: {...}}}``; each entry has
    ``model_latency``, ``model_fps`` (1000 / median), ``tracking_latency``, ``tracking_fps`` (1000 / mean,
    as :func:`tracking_latency`), the setup (compile / export) seconds and the speed-ups over the baseline.
    ``extra``: more networks timed in the same loop (label -> a built backend, or any module called like
    the network, such as the ANN anchor of benchmarks/bench_anchor.py). ``policy``: the process's thread
    policy (where it leaves the count open, the first backend measures it).
    """
    from sbmvtrack.tracking.backends import build_backend

    # The named backends first: where the thread count is left to measurement, the first one measures
    # it on the network it runs, and the rest (the baseline too) run at that count.
    named: dict[str, nn.Module] = {}
    for name in backends:
        named[backend_label(name, precision)] = backend = build_backend(model, name, precision, policy=policy)
        policy = _after_build(policy, backend.threads_choice)
    built = {BASELINE: build_backend(model, "eager", fuse=False, policy=policy), **named, **(extra or {})}
    rows = time_side_by_side({label: (cfg, b) for label, b in built.items()}, runs, frames, device)
    for label, b in built.items():
        described = b.describe() if hasattr(b, "describe") else {"setup_s": 0.0}
        rows[label] = {**described, **rows[label]}
    base = rows.get(BASELINE, {})
    for row in rows.values():
        for key in ("model_fps", "tracking_fps"):
            if key in row and key in base:
                row[f"speedup_{key.split('_')[0]}"] = row[key] / base[key]
    first = next(iter(named.values()))
    return {"baseline": BASELINE, "matmul_peak_gflops_fp32": matmul_peak_gflops(), "backends": rows,
            "frame_size": list(FRAME_SIZE), "threads": torch.get_num_threads(),
            "threads_choice": first.threads_choice}


def _after_build(policy: ThreadPolicy | None, choice: dict) -> ThreadPolicy | None:
    """The policy for the next backend: once one measured the count, the rest run at its choice."""
    measured_now = policy is not None and policy.measured is None and "ms_per_frame" in choice
    return policy.after(choice) if measured_now else policy


def _clip_stepper(tracker: OnlineTracker, clip: list[np.ndarray]):
    state = {"i": 0}

    def step() -> None:
        state["i"] += 1
        tracker.track(clip[state["i"] % len(clip)])

    return step


def format_threads_choice(choice: dict) -> str:
    """'2 (measured ...: 1 thread 12.3 ms, 2 threads 8.1 ms per frame)' or '1 (--threads 1)'."""
    ms = choice.get("ms_per_frame")
    timings = "; " + ", ".join(f"{n} thread{'s' if n != '1' else ''} {v:.1f} ms" for n, v in ms.items()) \
        + " per forward" if ms else ""
    return f"{choice['threads']} ({choice['from']}{timings})"


def format_comparison(report: dict) -> str:
    """The comparison as a text table (FPS from the mean / median / p95 latency)."""
    choice = report.get("threads_choice") or {}
    lines = [f"threads: {format_threads_choice(choice)}" if choice else f"threads: {report['threads']}",
             f"fp32 matmul peak {report['matmul_peak_gflops_fp32']:.0f} GFLOP/s, {report['threads']} threads; "
             f"speed-ups over {report['baseline']} (the training graph, eager fp32)",
             f"{'backend':22s} {'setup s':>8s} {'model FPS mean/median/p95':>28s} {'x':>6s} "
             f"{'end-to-end FPS mean/median/p95':>32s} {'x':>6s}"]
    def fps(lat: dict | None) -> str:
        return "-" if not lat else f"{lat['fps_mean']:.1f} / {lat['fps_median']:.1f} / {lat['fps_p95']:.1f}"

    for label, row in report["backends"].items():
        if "auto" in row:
            auto = row["auto"]
            how = f"reused from {auto['cache']}" if auto["reused"] else f"measured now, cached in {auto['cache']}"
            ms = ", ".join(f"{k} {v:.1f}" for k, v in (auto.get("ms_per_frame") or {}).items())
            lines.append(f"auto: {auto['backend']} ({how}; ms per forward: {ms})")
        lines.append(f"{label:22s} {row['setup_s']:8.1f} {fps(row.get('model_latency')):>28s} "
                     f"{row.get('speedup_model', float('nan')):6.2f} {fps(row.get('tracking_latency')):>32s} "
                     f"{row.get('speedup_tracking', float('nan')):6.2f}")
    return "\n".join(lines)
