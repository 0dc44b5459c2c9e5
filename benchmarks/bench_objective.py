"""CPU training-step time of the objective on a config (default: the tiny one), printed as JSON.

Four settings: tracking loss only, + EWSB (full), + MVTM (both), and both (plus EWSB in ``weighted``
mode, i.e. the recorder's rates without the saturation statistic). A step is zero_grad, the
objective (forward), backward and an AdamW step. Reference: one extra forward + backward of the
network on the same batch, both of the backbone alone (``forward_features``, what the MVTM masked branch
runs) and of the whole clean step without the optimizer. Settings are timed in interleaved rounds, so
that drift on a shared machine hits every setting alike; the minimum and the median over rounds are
reported (on a loaded machine the minimum is the more stable one).

Targets: the EWSB recorder adds <= 10 % (``ewsb_overhead``), and MVTM costs <= 1.2x one extra
forward + backward (``mvtm_vs_extra_fb_backbone``; ``mvtm_vs_extra_fb_full`` uses the full network).

    python benchmarks/bench_objective.py [--config configs/sbmvtrack_tiny.yaml] [--batch 16] [--rounds 10]
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import time
from collections.abc import Callable

from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.timing import host_stamp
from sbmvtrack.losses.objective import build_objective
from sbmvtrack.models import build_model

# name -> (loss.ewsb.mode, loss.mvtm.mode); "ewsb_rates" (budget term only) isolates the recorder's rates.
SETTINGS = {"track": ("off", "off"), "ewsb": ("full", "off"), "mvtm": ("off", "both"), "both": ("full", "both"),
            "ewsb_rates": ("weighted", "off")}


def make_batch(cfg, batch: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    t, s = cfg.model.template_size, cfg.model.search_size
    centre = 0.5 + 0.1 * (torch.rand(batch, 2, generator=g) - 0.5)
    wh = 0.25 * torch.exp(0.25 * torch.randn(batch, 2, generator=g))
    return {
        "z1": torch.randn(batch, 3, t, t, generator=g), "z2": torch.randn(batch, 3, t, t, generator=g),
        "x": torch.randn(batch, 3, s, s, generator=g),
        "z1_box": torch.tensor([[0.25, 0.25, 0.5, 0.5]]).repeat(batch, 1),
        "z2_box": torch.tensor([[0.25, 0.25, 0.5, 0.5]]).repeat(batch, 1),
        "x_box": torch.cat([centre - wh / 2, wh], dim=1),
    }


def step_fn(cfg, model, batch, ewsb: str, mvtm: str) -> Callable[[], None]:
    loss_cfg = copy.deepcopy(cfg.loss)
    loss_cfg.ewsb.mode, loss_cfg.mvtm.mode = ewsb, mvtm
    objective = build_objective(loss_cfg, model, seed=0)
    params = list(model.parameters()) + list(objective.parameters())
    opt = torch.optim.AdamW(params, lr=1e-6)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        loss, _ = objective(model, batch)
        loss.backward()
        opt.step()

    return step


def extra_fb_fns(model, batch) -> dict[str, Callable[[], None]]:
    layouts = model.sample_layouts(batch["x"].shape[0], torch.Generator().manual_seed(0))

    def backbone() -> None:
        model.zero_grad(set_to_none=True)
        feats = model.forward_features(batch["z1"], batch["z2"], batch["x"], layouts=layouts)
        sum(f.square().mean() for f in feats.values()).backward()

    def full() -> None:
        model.zero_grad(set_to_none=True)
        out = model(batch["z1"], batch["z2"], batch["x"], layouts=layouts)
        (out["score_map"].mean() + out["pred_boxes"].mean()).backward()

    return {"extra_fb_backbone": backbone, "extra_fb_full": full}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/sbmvtrack_tiny.yaml")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    apply_policy(args.threads)
    torch.manual_seed(0)
    cfg = load_config(args.config)
    model = build_model(cfg.model).train()
    batch = make_batch(cfg, args.batch)
    fns = {name: step_fn(cfg, model, batch, *modes) for name, modes in SETTINGS.items()}
    fns.update(extra_fb_fns(model, batch))
    for _ in range(args.warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(args.rounds):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    result = {"config": args.config, "batch": args.batch, "threads": args.threads, "rounds": args.rounds,
              "device": "cpu", "host": host_stamp(0)}  # seed 0: the batch's and the weights' seed
    # The minimum is the estimate least disturbed by other load on a shared machine; the median is kept too.
    for label, reduce in (("min", min), ("median", statistics.median)):
        t = {name: reduce(ts) for name, ts in times.items()}
        mvtm_extra = t["mvtm"] - t["track"]
        result[label] = {
            "step_s": {k: round(v, 5) for k, v in t.items()},
            "ewsb_overhead": round(t["ewsb"] / t["track"] - 1, 4),
            "ewsb_overhead_with_mvtm": round(t["both"] / t["mvtm"] - 1, 4),
            "ewsb_rates_only_overhead": round(t["ewsb_rates"] / t["track"] - 1, 4),
            "mvtm_vs_extra_fb_backbone": round(mvtm_extra / t["extra_fb_backbone"], 4),
            "mvtm_vs_extra_fb_full": round(mvtm_extra / t["extra_fb_full"], 4),
        }
    result["targets"] = {"ewsb_overhead": 0.10, "mvtm_vs_extra_fb": 1.2}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
