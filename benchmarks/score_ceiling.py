"""How close a checkpoint's score map runs to its ceiling. The score branch ends in a 1x1 conv over spiking
channels (each at most 1), so its largest logit is the bias plus the sum of the positive weights; a peak at
that ceiling cannot be ranked against another one, and a confidence above it never reaches the template
update. Tracks the first ``--frames`` frames of ``--sequences`` sequences of each validation split with the
paper's inference and prints one JSON object: the ceiling, the quantiles of the raw and windowed peaks,
and how many frames have cells tied at the maximum.

    python benchmarks/score_ceiling.py --checkpoint sbmvtrack/weights/sbmvtrack_release.pt
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import torch

from sbmvtrack.apps.demo import make_data
from sbmvtrack.apps.experiments import FULL
from sbmvtrack.data.datasets import build_dataset
from sbmvtrack.data.images import read_image_rgb
from sbmvtrack.foundation.runtime import set_threads
from sbmvtrack.foundation.timing import host_stamp
from sbmvtrack.models.checkpoint import load_inference_model
from sbmvtrack.models.head import score_logit_ceiling
from sbmvtrack.models.pretrained import file_sha256
from sbmvtrack.tracking.online import OnlineTracker, hann_window

QUANTILES = (0.1, 0.5, 0.9, 1.0)
TIE = 1e-7  # cells within this of the maximum count as tied


def ceiling(model: torch.nn.Module) -> dict:
    logit = score_logit_ceiling(model.head)
    return {"output_conv_inputs": model.head.score.out.weight.shape[1], "max_logit": round(logit, 4),
            "max_score": round(1.0 / (1.0 + math.exp(-logit)), 4)}


def raw_score_maps(model: torch.nn.Module, cfg, sequences: list, frames: int) -> torch.Tensor:
    """The raw (unwindowed) score map of every tracked frame, (N, H, W)."""
    maps: list[torch.Tensor] = []
    hook = model.head.score.register_forward_hook(lambda _m, _i, o: maps.append(torch.sigmoid(o[0, 0])))
    try:
        for seq in sequences:
            tracker = OnlineTracker(model, cfg.tracker, cfg.model, record_rates=False)
            tracker.init(read_image_rgb(seq.frames[0]), seq.boxes[0])
            for path in seq.frames[1:frames + 1]:
                tracker.track(read_image_rgb(path))
    finally:
        hook.remove()
    return torch.stack(maps)


def peak_stats(maps: torch.Tensor) -> dict:
    flat = maps.flatten(1)
    peak = flat.max(1).values
    ties = (flat >= peak[:, None] - TIE).sum(1)
    return {"peak_quantiles": [round(float(q), 4) for q in np.quantile(peak.numpy(), QUANTILES)],
            "frames_with_tied_maximum": int((ties > 1).sum())}


def main() -> int:
    set_threads(1)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--data", type=Path, default=Path("runs/demo/data"), help="the demo's benchmarks (made if missing)")
    p.add_argument("--sequences", type=int, default=6)
    p.add_argument("--frames", type=int, default=59)
    args = p.parse_args()
    data, _ = make_data(args.data, FULL)
    model, cfg = load_inference_model(args.checkpoint)
    report: dict = {"host": host_stamp(), "checkpoint": str(args.checkpoint),
                    "checkpoint_sha256": file_sha256(args.checkpoint), "ceiling": ceiling(model),
                    "quantiles": QUANTILES, "splits": {}}
    for bench in ("photo", "synthetic"):
        sequences = list(build_dataset("synthetic", data[bench] / "val"))[:args.sequences]
        maps = raw_score_maps(model, cfg, sequences, args.frames)
        window = torch.from_numpy(hann_window(*maps.shape[-2:])).to(maps.dtype)
        report["splits"][f"{bench}_val"] = {"frames": len(maps), "raw": peak_stats(maps),
                                            "windowed": peak_stats(maps * window)}
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
