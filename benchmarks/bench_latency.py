"""Capture-to-box latency of the Python API (sbmvtrack.Tracker.update on a BGR frame: colour conversion,
crop, forward, decode) for several configs and backends side by side, on 1280x720 frames. Prints one
JSON object with the host (``timing.host_stamp``: CPU model, ISA flags, library versions, seed).

The weights are random (seeded; no checkpoint needed): the CPU runs the same dense convolutions and
attention whatever the weights are, so the time per frame is the trained model's. A frame is handed
to the tracker as it arrives and the tracker is idle (no queueing): this is the latency a camera slower
than the tracker sees; with a faster camera the latest-frame policy of `sbmvtrack track` adds at most one
camera period of waiting.

    .venv/bin/python benchmarks/bench_latency.py                       # tiny, release and S; eager, onnxruntime
    .venv/bin/python benchmarks/bench_latency.py --backends eager compile onnxruntime --threads 2

The default leaves out ``compile``: its inductor build on a cold cache took 148 s of a 226 s run on the
project's shared 2-core host, against a default run of under 2 minutes; name it to include it.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time

from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import cv2
import numpy as np
import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.timing import host_stamp
from sbmvtrack.models import build_model
from sbmvtrack.tracking.api import Tracker
from sbmvtrack.tracking.backend_options import BACKENDS
from sbmvtrack.tracking.backends import BackendError, build_backend
from sbmvtrack.tracking.online import OnlineTracker

# name -> (config, --set overrides). release: the shipped network (a 16x16 score map at stride 8 from the
# 64/128 px inputs); release_first: the first release recipe's network (an 8x8 map at stride 16);
# release_map16: the first recipe's widths at the paper's input sizes (template 128 px, search 256 px: a 16x16
# map at stride 16), the structural lever of the model card, for its cost.
FIRST = "configs/sbmvtrack_release_first.yaml"
CONFIGS = {"tiny": ("configs/sbmvtrack_tiny.yaml", []), "release": ("configs/sbmvtrack_release.yaml", []),
           "S": ("configs/sbmvtrack_s.yaml", []), "release_first": (FIRST, []),
           "release_map16": (FIRST, ["model.template_size=128", "model.search_size=256"])}
DEFAULT_CONFIGS = ["tiny", "release", "S"]
WIDTH, HEIGHT = 1280, 720
WARMUP = 3  # frames tracked before timing: first-call allocations and caches


def frames(count: int, seed: int) -> list[np.ndarray]:
    """1280x720 BGR frames: a textured background and a square target moving 4 px right per frame."""
    rng = np.random.default_rng(seed)
    background = cv2.resize(rng.integers(0, 256, (HEIGHT // 16, WIDTH // 16, 3), dtype=np.uint8), (WIDTH, HEIGHT),
                            interpolation=cv2.INTER_NEAREST)
    out = []
    for i in range(count):
        image = background.copy()
        x = 400 + 4 * i
        cv2.rectangle(image, (x, 330), (x + 59, 389), (30, 30, 220), -1)
        out.append(image)
    return out


def available_backends(with_compile: bool = False) -> list[str]:
    """The backends this install can run (onnxruntime only with its extra installed); compile on request."""
    return [b for b in BACKENDS if (b != "onnxruntime" or importlib.util.find_spec("onnxruntime") is not None)
            and (b != "compile" or with_compile)]


def time_one(cfg, model: torch.nn.Module, backend: str, clip: list[np.ndarray]) -> dict:
    start = time.perf_counter()
    net = build_backend(model, backend)
    setup_s = time.perf_counter() - start
    tracker = Tracker(OnlineTracker(net, cfg.tracker, cfg.model, record_rates=False))
    tracker.init(clip[0], (400.0, 330.0, 60.0, 60.0))
    latency = []
    for i, frame in enumerate(clip[1:]):
        arrived = time.perf_counter()
        tracker.update(frame)
        if i >= WARMUP:
            latency.append((time.perf_counter() - arrived) * 1e3)
    p50, p95 = np.percentile(latency, [50, 95])
    return {"p50_ms": round(float(p50), 2), "p95_ms": round(float(p95), 2), "max_ms": round(max(latency), 2),
            "fps_at_p50": round(1e3 / float(p50), 1), "frames_timed": len(latency), "setup_s": round(setup_s, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", default=DEFAULT_CONFIGS, choices=list(CONFIGS))
    parser.add_argument("--backends", nargs="+", default=None, choices=BACKENDS,
                        help="default: eager and onnxruntime (when installed); compile takes minutes to build")
    parser.add_argument("--frames", type=int, default=20, help="timed frames per (config, backend)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: the cores it may use)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    policy = apply_policy(args.threads)
    clip = frames(args.frames + WARMUP + 1, args.seed)
    backends = args.backends or available_backends()
    report = {"host": {**host_stamp(args.seed), "threads": torch.get_num_threads()},
              "thread_policy": policy.describe(), "frame": f"{WIDTH}x{HEIGHT} BGR uint8",
              "weights": f"random init, seed {args.seed} (latency does not depend on the weights)",
              "measured": "Tracker.update: capture (frame in memory) to box, tracker idle when the frame arrives",
              "results": {}, "refused": {}}
    started = time.perf_counter()
    for name in args.configs:
        cfg = load_config(*CONFIGS[name])
        torch.manual_seed(args.seed)
        model = build_model(cfg.model).eval()
        for backend in backends:
            try:
                report["results"].setdefault(name, {})[backend] = time_one(cfg, model, backend, clip)
            except BackendError as err:
                report["refused"][f"{name}/{backend}"] = str(err)
    report["bench_s"] = round(time.perf_counter() - started, 1)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
