"""Does the demo's training give the same weights at another CPU dispatch level, and what does pinning the
kernels cost? Printed as one JSON object.

The demo's recipe (``configs/demo.yaml`` on small photo + synthetic training splits generated here, the
demo's batch, schedule and one torch thread) is trained for ``--steps`` optimizer steps in a fresh
subprocess per kernel setting:

- ``native``: the environment this host gives (the demo as it runs today);
- ``pinned_avx2``: oneDNN capped at AVX2 (``ONEDNN_MAX_CPU_ISA``) and torch's own kernels at AVX2
  (``ATEN_CPU_CAPABILITY``), the pin that item 4 of issue 31 asks about;
- ``pinned_avx2_mkl``: that, and MKL (torch's BLAS on x86: the linear layers' matmuls) pinned to its AVX2
  code path with conditional numerical reproducibility (``MKL_ENABLE_INSTRUCTIONS``, ``MKL_CBWR``);
- ``lower``: the lower dispatch level of ``tests/dispatch.py`` (``make test-lowisa``), the closest this
  host comes to showing what a CPU with other kernels computes; on request its torch variables alone
  (``lower_torch``) or its numpy / OpenCV / OpenBLAS ones alone (``lower_data``: the loader's crops).

Every setting trains at the demo's one torch thread (``experiments.TRAIN_THREADS``), so the thread count
is pinned in all of them. For each setting: the sha256 of the final weights (the state dict's bytes),
the largest weight difference from ``native``, the mean and median wall time of a step after the first
``--warmup`` (the trainer's ``step_s``), the mean CPU seconds of such a step in the training process (data
loading runs in the loader's worker), and each one's cost relative to native's run of the same round. On a
shared host the CPU time is the steadier figure: wall time also counts waiting for a core.
The settings run round-robin for ``--rounds`` rounds in one run, so load drift hits them alike; a
setting's hashes must also agree across its rounds.

On an AVX2 host ``native`` and ``pinned_avx2`` dispatch the same kernels; whether the pin gives an
AVX-512 host the AVX2 host's weights needs that host (run this there and compare the hashes).

    python benchmarks/bench_train_isa.py [--steps 30] [--warmup 5] [--rounds 2] [--settings native lower]
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sbmvtrack.foundation.runtime import set_wait_policy

set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch  # noqa: E402

from sbmvtrack.foundation.timing import DISPATCH_VARS, host_stamp  # noqa: E402
from sbmvtrack.models.checkpoint import load_checkpoint  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
HERE = Path(__file__).resolve()


def lower_dispatch_env() -> dict[str, str]:
    """``LOWER_DISPATCH_ENV`` of tests/dispatch.py, its one definition; read from its file, as tests/ is not
    an installed package."""
    spec = importlib.util.spec_from_file_location("sbmvtrack_tests_dispatch", REPO / "tests" / "dispatch.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return dict(module.LOWER_DISPATCH_ENV)


# The variables of the lower level that reach torch's kernels (ATen, oneDNN, MKL); the rest reach the data
# pipeline (numpy, OpenCV, OpenBLAS), which the loader's crops run through.
TORCH_VARS = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS")
DEFAULT_SETTINGS = ("native", "pinned_avx2", "pinned_avx2_mkl", "lower")


def kernel_settings() -> dict[str, dict[str, str]]:
    pinned = {"ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"}
    lower = lower_dispatch_env()
    return {"native": {}, "pinned_avx2": pinned,
            "pinned_avx2_mkl": {**pinned, "MKL_ENABLE_INSTRUCTIONS": "AVX2", "MKL_CBWR": "AVX2"},
            "lower": lower,
            "lower_torch": {k: v for k, v in lower.items() if k in TORCH_VARS},
            "lower_data": {k: v for k, v in lower.items() if k not in TORCH_VARS}}


def child_env(setting: dict[str, str]) -> dict[str, str]:
    """This environment without any dispatch variable of its own (a user's would leak into ``native``), plus
    the setting's."""
    return {**{k: v for k, v in os.environ.items() if k not in DISPATCH_VARS}, **setting}


def weights_sha256(state: dict[str, torch.Tensor]) -> str:
    digest = hashlib.sha256()
    for key in sorted(state):
        digest.update(key.encode())
        digest.update(state[key].detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def max_abs_diff(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> float:
    return max(float((a[k].double() - b[k].double()).abs().max()) if a[k].numel() else 0.0 for k in a)


def run_child(config: Path, run_dir: Path, warmup: int) -> dict:
    """Train ``config`` into ``run_dir`` as the demo does (``runtime.threads_for(TRAIN_THREADS)``: one thread) and
    summarize the log, with the CPU seconds of each optimizer step in this process."""
    from sbmvtrack.apps.experiments import FINAL_MODEL, TRAIN_THREADS
    from sbmvtrack.foundation.config.loading import load_config
    from sbmvtrack.foundation.runtime import threads_for
    from sbmvtrack.training import distributed as ddp
    from sbmvtrack.training.logger import LOG_NAME, read_log
    from sbmvtrack.training.trainer import Trainer

    cfg = load_config(config)
    with ddp.process_group(cfg.train.device) as info:  # one process: torchrun's variables unset
        trainer = Trainer(cfg, run_dir, info=info)
        step, cpu_s = trainer._train_step, []

        def timed(*args: object, **kwargs: object) -> None:
            # CPU time of the one training thread: barely moved by other processes on a shared host, unlike wall time
            start = time.process_time()
            try:
                step(*args, **kwargs)
            finally:
                cpu_s.append(time.process_time() - start)

        trainer._train_step = timed
        with threads_for(TRAIN_THREADS):
            summary = trainer.run()
            threads = torch.get_num_threads()
    records = read_log(run_dir / LOG_NAME)
    wall = [r["step_s"] for r in records if r["step"] > warmup]
    state = load_checkpoint(run_dir / FINAL_MODEL)["model"]
    return {"host": host_stamp(cfg.train.seed), "threads": threads, "steps": summary.get("steps"),
            "timed_steps": len(wall), "step_s_mean": statistics.fmean(wall), "step_s_median": statistics.median(wall),
            "cpu_s_mean": statistics.fmean(cpu_s[warmup:]), "last_loss": records[-1]["loss"],
            "weights_sha256": weights_sha256(state)}


def generate(tmp: Path, steps: int) -> Path:
    """Small photo and synthetic training splits and the demo's training config on them, stopped after
    ``steps`` optimizer steps (the schedule is the demo's: max_steps only stops it)."""
    from sbmvtrack.apps.demo import default_config_path, make_data, training_config
    from sbmvtrack.apps.experiments import DemoSettings, SyntheticData
    from sbmvtrack.data.synthetic.writer import BenchmarkPlan
    from sbmvtrack.foundation.config.loading import save_config

    plan = BenchmarkPlan(n_train=6, n_test=0, seed=0, train_frames=40)
    settings = DemoSettings(photo=SyntheticData(plan, "photo"), synthetic=SyntheticData(plan), opencv=(), workers=1,
                            overrides=(f"train.max_steps={steps}", "train.log_every=1", "train.ckpt_every_epochs=0",
                                       "train.ckpt_every_minutes=0"))
    data, _ = make_data(tmp / "data", settings)
    config = tmp / "train.yaml"
    save_config(training_config(default_config_path(), data, settings), config)
    return config


def run_parent(args: argparse.Namespace) -> dict:
    settings = {k: v for k, v in kernel_settings().items() if k in args.settings}
    with tempfile.TemporaryDirectory(prefix="bench_train_isa_") as name:
        tmp = Path(name)
        config = generate(tmp, args.steps)
        runs: dict[str, list[dict]] = {k: [] for k in settings}
        for r in range(args.rounds):
            for key, env in settings.items():
                run_dir = tmp / f"{key}_{r}"
                print(f"[bench_train_isa] round {r + 1}/{args.rounds}: {key}", file=sys.stderr, flush=True)
                out = subprocess.run([sys.executable, str(HERE), "--child", str(config), "--run-dir", str(run_dir),
                                      "--warmup", str(args.warmup)], env=child_env(env), check=True,
                                     stdout=subprocess.PIPE, text=True)
                runs[key].append(json.loads(out.stdout.strip().splitlines()[-1]))
        final = {k: load_checkpoint(tmp / f"{k}_0" / "model_final.pt")["model"] for k in settings}
    result: dict = {"benchmark": "train_isa", "host": host_stamp(), "config": "configs/demo.yaml",
                    "steps": args.steps, "warmup_steps": args.warmup, "rounds": args.rounds, "settings": {}}
    base = "native" if "native" in settings else None
    for key, env in settings.items():
        hashes = [r["weights_sha256"] for r in runs[key]]
        entry = {"env": env, "cpu_capability": runs[key][0]["host"]["cpu_capability"],
                 "threads": runs[key][0]["threads"], "weights_sha256": hashes[0],
                 "repeats_across_rounds": len(set(hashes)) == 1,
                 "step_s_mean": [round(r["step_s_mean"], 4) for r in runs[key]],
                 "step_s_median": [round(r["step_s_median"], 4) for r in runs[key]],
                 "cpu_s_mean": [round(r["cpu_s_mean"], 4) for r in runs[key]],
                 "last_loss": runs[key][0]["last_loss"]}
        if base is not None:
            entry["same_weights_as_native"] = hashes[0] == runs[base][0]["weights_sha256"]
            entry["max_abs_weight_diff_vs_native"] = max_abs_diff(final[key], final[base])
            # per round, side by side: the cost of this setting relative to native's run of the same round
            for what in ("step_s", "cpu_s"):
                ratios = [a[f"{what}_mean"] / b[f"{what}_mean"] for a, b in zip(runs[key], runs[base], strict=True)]
                entry[f"{what}_vs_native"] = [round(x, 3) for x in ratios]
                entry[f"{what}_cost_vs_native_median"] = round(statistics.median(ratios) - 1, 3)
        result["settings"][key] = entry
    return result


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=30, help="optimizer steps of each training run")
    p.add_argument("--warmup", type=int, default=5, help="first steps left out of the step time")
    p.add_argument("--rounds", type=int, default=2, help="round-robin runs of every setting")
    p.add_argument("--settings", nargs="+", default=list(DEFAULT_SETTINGS), choices=list(kernel_settings()),
                   help="lower_torch / lower_data: the lower level's torch or data-pipeline variables alone")
    p.add_argument("--child", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--run-dir", type=Path, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child is not None:
        print(json.dumps(run_child(args.child, args.run_dir, args.warmup)))
        return
    print(json.dumps(run_parent(args), indent=1))


if __name__ == "__main__":
    main()
