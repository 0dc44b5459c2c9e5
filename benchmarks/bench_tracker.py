"""Online-tracker speed: per-frame time of OnlineTracker.track (crop + forward + decode + rate recording)
against the bare network forward, on random weights and random 640x360 frames. Prints one JSON object.

    .venv/bin/python benchmarks/bench_tracker.py --config configs/sbmvtrack.yaml --frames 30 --threads 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import numpy as np
import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.timing import host_stamp
from sbmvtrack.models import build_model
from sbmvtrack.tracking.online import OnlineTracker


def _time_tracker(tracker: OnlineTracker, frames: list[np.ndarray]) -> list[float]:
    tracker.init(frames[0], np.array([300.0, 160.0, 30.0, 24.0]))
    times = []
    for frame in frames[1:]:
        start = time.perf_counter()
        tracker.track(frame)
        times.append(time.perf_counter() - start)
    return times


def _time_forward(model: torch.nn.Module, cfg, runs: int, device: torch.device) -> list[float]:
    t, s = cfg.model.template_size, cfg.model.search_size
    z = torch.randn(1, 3, t, t, device=device)
    x = torch.randn(1, 3, s, s, device=device)
    times = []
    with torch.inference_mode():
        model(z, z, x)
        for _ in range(runs):
            start = time.perf_counter()
            out = model(z, z, x)
            float(out["score_map"].max())  # synchronizes like the tracker's read-back does
            times.append(time.perf_counter() - start)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="configs/sbmvtrack.yaml")
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    apply_policy(args.threads)
    torch.manual_seed(0)
    cfg = load_config(args.config)
    device = torch.device(args.device)
    model = build_model(cfg.model).eval().to(device)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (360, 640, 3), dtype=np.uint8) for _ in range(args.frames + 1)]
    result = {"config": args.config, "device": str(device), "threads": torch.get_num_threads(),
              "frames": args.frames, "host": host_stamp(0)}  # seed 0: the weights' and the frames' seed
    for label, record in (("track_with_rates", True), ("track_no_rates", False)):
        times = _time_tracker(OnlineTracker(model, cfg.tracker, cfg.model, device, record), frames)[1:]
        result[f"{label}_ms_median"] = round(1000 * statistics.median(times), 2)
        result[f"{label}_fps"] = round(1 / statistics.median(times), 1)
    fwd = _time_forward(model, cfg, args.frames, device)
    result["forward_ms_median"] = round(1000 * statistics.median(fwd), 2)
    result["forward_fps"] = round(1 / statistics.median(fwd), 1)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
