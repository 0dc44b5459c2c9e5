"""The demo's cost, printed as one JSON object: phase times of one `sbmvtrack demo` run and the tiny
config's training throughput in fp32 against bf16 autocast, measured side by side in this process.

    python benchmarks/bench_demo.py [--output DIR] [--skip-demo] [--rounds 4] [--steps 3]

The demo runs into ``--output`` (default: a temp folder, so a fresh run); its phase times come from the
``demo.json`` it writes. The throughput part alternates fp32 and bf16 training steps (model + objective +
AdamW on a fixed batch of real training pairs) for ``--rounds`` rounds and reports the medians, so both
precisions see the same machine load. bf16 is only worth it where the CPU has bf16 units (AMX or
AVX512-BF16, listed under ``bf16_hardware``); elsewhere it runs emulated and slower.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch

from sbmvtrack.apps.demo import default_config_path, make_data, run_demo, training_config
from sbmvtrack.apps.experiments import FULL
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.timing import cpu_flags, host_stamp
from sbmvtrack.losses.objective import build_objective
from sbmvtrack.models import build_model


def training_step_seconds(data: dict[str, Path], rounds: int, steps: int) -> dict[str, float]:
    cfg = training_config(default_config_path(), data, FULL)
    from sbmvtrack.data.loader import build_train_dataset

    dataset = build_train_dataset(cfg.data, cfg.model, cfg.train.seed)
    items = [dataset[i] for i in range(cfg.train.batch_size)]
    batch = {k: torch.stack([it[k] for it in items]) for k in items[0]}
    torch.manual_seed(0)
    model = build_model(cfg.model).train()
    objective = build_objective(cfg.loss, model)
    params = list(model.parameters()) + list(objective.parameters())
    optimizer = torch.optim.AdamW(params, lr=1e-4)

    def step(bf16: bool) -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss, _ = objective(model, batch)
        loss.float().backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)

    times: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for _ in range(rounds):
        for name in times:
            step(name == "bf16")  # untimed: allocator and kernel warm-up for this precision
            start = time.perf_counter()
            for _ in range(steps):
                step(name == "bf16")
            times[name].append((time.perf_counter() - start) / steps)
    out = {f"{k}_step_s": statistics.median(v) for k, v in times.items()}
    out.update({f"{k}_pairs_per_s": cfg.train.batch_size / out[f"{k}_step_s"] for k in times})
    out["bf16_speedup"] = out["fp32_step_s"] / out["bf16_step_s"]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--output", default=None, help="demo output folder (default: a fresh temp folder)")
    p.add_argument("--skip-demo", action="store_true", help="only the fp32 / bf16 training throughput")
    p.add_argument("--rounds", type=int, default=4)
    p.add_argument("--steps", type=int, default=3, help="timed steps per round and precision")
    args = p.parse_args()
    apply_policy()
    flags = cpu_flags()
    seed = load_config(default_config_path()).train.seed  # the demo's training seed (FULL overrides none)
    result = {"benchmark": "demo", "host": host_stamp(seed), "threads": torch.get_num_threads(),
              "bf16_hardware": sorted(f for f in ("amx_bf16", "avx512_bf16") if f in flags)}
    with tempfile.TemporaryDirectory(prefix="bench_demo_") as tmp:
        out = Path(args.output) if args.output else Path(tmp) / "demo"
        if not args.skip_demo:
            run_demo(out, FULL, default_config_path(), from_scratch=True)
            demo = json.loads((out / "report" / "demo.json").read_text())
            result["phase_seconds"] = demo["seconds"]
            result["train_steps"] = demo["train"].get("steps")
            result["train_pairs_per_s"] = demo["train"].get("pairs_per_s")
        data, _ = make_data(out / "data", FULL)
        result["training_step"] = training_step_seconds(data, args.rounds, args.steps)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
