"""Device-to-host syncs per training step on CUDA, counted by ``torch.cuda.set_sync_debug_mode``.

The real trainer on the tiny config (EWSB + MVTM, random layouts) for ``--steps`` steps, logging every
``--log-every``; every synchronizing CUDA call inside a step (or its log line) is counted for that step.
The claim checked: 0 on a step that does not log, at most 1 on a step that does. Prints one JSON object.

    python benchmarks/check_syncs.py --data DIR [--steps 12] [--log-every 4] [--amp bf16]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import warnings
from pathlib import Path

import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.timing import hardware_stamp
from sbmvtrack.training import distributed as ddp
from sbmvtrack.training.trainer import Trainer


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="GOT-10k-layout training folder")
    p.add_argument("--config", default="configs/sbmvtrack_tiny.yaml")
    p.add_argument("--steps", type=int, default=12)
    p.add_argument("--log-every", type=int, default=4)
    p.add_argument("--amp", default="off", choices=["off", "bf16", "fp16"])
    args = p.parse_args()
    if not torch.cuda.is_available():
        raise SystemExit("check_syncs needs CUDA")
    with tempfile.TemporaryDirectory(prefix="check_syncs_") as tmp, ddp.process_group("cuda") as info:
        cfg = load_config(args.config, [
            f"data.datasets=[{{name: got10k, root: '{args.data}', split: train}}]", "train.batch_size=8",
            f"data.pairs_per_epoch={8 * args.steps}", "train.epochs=1", f"train.max_steps={args.steps}",
            f"train.log_every={args.log_every}", "train.ckpt_every_epochs=0", "train.ckpt_every_minutes=0",
            "train.device=cuda", f"train.amp='{args.amp}'", "data.num_workers=2"])
        trainer = Trainer(cfg, Path(tmp) / "run", info=info)
        syncs: dict[int, list[str]] = {}

        def counted(method, offset):
            def run(*a, **k):
                step = trainer.step + offset
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    torch.cuda.set_sync_debug_mode("warn")
                    try:
                        return method(*a, **k)
                    finally:
                        torch.cuda.set_sync_debug_mode("default")
                        found = [str(w.message).splitlines()[0] for w in caught if "synchroniz" in str(w.message)]
                        syncs.setdefault(step, []).extend(found)
            return run

        trainer._train_step = counted(trainer._train_step, 1)
        trainer._log = counted(trainer._log, 0)
        summary = trainer.run()
    logged = [s for s in syncs if s % args.log_every == 0 or s == args.steps]
    steady = {s: v for s, v in syncs.items() if s > 1}  # step 1 holds one-time set-up (lazy init, autotuning)
    out = {"check": "cuda_syncs_per_step", "host": hardware_stamp(torch.device("cuda"), seed=cfg.train.seed),
           "amp": args.amp, "steps": summary["steps"],
           "syncs_per_step": {str(s): len(v) for s, v in sorted(syncs.items())},
           "max_on_non_logged_steps": max((len(v) for s, v in steady.items() if s not in logged), default=0),
           "max_on_logged_steps": max((len(v) for s, v in steady.items() if s in logged), default=0),
           "examples": sorted({m for v in syncs.values() for m in v})[:5]}
    out["ok"] = out["max_on_non_logged_steps"] == 0 and out["max_on_logged_steps"] <= 1
    print(json.dumps(out))


if __name__ == "__main__":
    main()
