"""Spike-train mode against integer mode on a trained model: how many spike values differ, and by how much
the output moves. Prints one JSON object.

Both modes compute the same sums in exact arithmetic (a layer fed k/D accumulates its weights over k of D
binary slots), but in fp32 the summation order differs, so a membrane within ~1e-7 of a rounding boundary
(x.5) can round the other way; the changed spike then feeds every later layer.

    python benchmarks/spike_train_flips.py [--checkpoint RUN/train/model_final.pt --root DATA/test]

(default: the model and the test split of a finished `make demo`, under runs/demo)

Inputs: for every sequence of the (UAV123-layout synthetic) split, the first frame's template and the search
crop centred on the ground truth of every ``--stride``-th frame, i.e. the network's real operating inputs
without the tracker's feedback (both modes see identical images).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch  # noqa: E402

from sbmvtrack.data.datasets import build_dataset  # noqa: E402
from sbmvtrack.evaluation.diagnostics import gt_crops  # noqa: E402
from sbmvtrack.foundation.timing import host_stamp  # noqa: E402
from sbmvtrack.models.checkpoint import load_inference_model  # noqa: E402
from sbmvtrack.models.head import decode_boxes  # noqa: E402
from sbmvtrack.models.neuron import NILIF  # noqa: E402


def run_mode(model: torch.nn.Module, inputs: tuple, spike_mode: bool) -> tuple[dict, list[torch.Tensor]]:
    """The model's outputs and every neuron's integer levels (in call order) in one mode."""
    neurons = [m for m in model.modules() if isinstance(m, NILIF)]
    levels: list[torch.Tensor] = []

    def record(neuron: NILIF, s: torch.Tensor) -> None:
        levels.append(torch.round(s.detach() * neuron.levels).to(torch.int8))

    for m in neurons:
        m.spike_mode, m.recorder = spike_mode, record
    try:
        with torch.no_grad():
            out = model(*inputs)
    finally:
        for m in neurons:
            m.spike_mode, m.recorder = False, None
    return out, levels


def measure(checkpoint: str, root: str, stride: int) -> dict:
    model, cfg = load_inference_model(checkpoint)
    model.eval()
    sequences = list(build_dataset("synthetic", root))
    frames = flipped = total = frames_with_flip = boxes_moved = 0
    max_map_diff = max_box_px = 0.0
    for z1, x, _, _ in gt_crops(cfg, sequences, stride):
        inputs = (z1, z1, x)
        out_i, lev_i = run_mode(model, inputs, spike_mode=False)
        out_s, lev_s = run_mode(model, inputs, spike_mode=True)
        diff = sum(int((a != b).sum()) for a, b in zip(lev_i, lev_s, strict=True))
        frames += 1
        total += sum(a.numel() for a in lev_i)
        flipped += diff
        frames_with_flip += diff > 0
        for key in ("score_map", "size_map", "offset_map"):
            max_map_diff = max(max_map_diff, float((out_i[key] - out_s[key]).abs().max()))
        box_i = decode_boxes(out_i["score_map"], out_i["size_map"], out_i["offset_map"])[0]
        box_s = decode_boxes(out_s["score_map"], out_s["size_map"], out_s["offset_map"])[0]
        px = float((box_i - box_s).abs().max()) * cfg.model.search_size
        max_box_px = max(max_box_px, px)
        boxes_moved += px > 0.5
    return {"checkpoint": checkpoint, "root": root, "frames": frames, "spike_values": total,
            "flipped_values": flipped, "flip_rate": flipped / total if total else 0.0,
            "frames_with_any_flip": frames_with_flip, "frames_box_moved_over_0.5px": boxes_moved,
            "max_abs_map_diff": max_map_diff, "max_box_diff_px_in_crop": max_box_px}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="runs/demo/train/model_final.pt")
    p.add_argument("--root", default="runs/demo/data/synthetic/test", help="a synthetic split folder (UAV123 layout)")
    p.add_argument("--stride", type=int, default=10)
    args = p.parse_args()
    if not Path(args.checkpoint).is_file():
        sys.exit(f"spike_train_flips: no checkpoint {args.checkpoint} (run `make demo` first, or pass --checkpoint)")
    apply_policy(1)
    print(json.dumps({**measure(args.checkpoint, args.root, args.stride), "host": host_stamp()}, indent=1))


if __name__ == "__main__":
    main()
