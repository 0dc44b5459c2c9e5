"""The real trainer on the real tiny network, objective and data pipeline (synthetic data), run as
``sbmvtrack train`` subprocesses: SIGKILL + ``--resume`` equivalence, a 2-process ``torchrun`` gloo
run, and the JSONL log keys.

Bit-exact resume on CPU holds because (1) every random draw of a step comes from state that the
checkpoint holds (global python / numpy / torch RNGs and the objective's own generator, per rank),
(2) data items are a function of (seed, epoch, index) and are fetched with the global RNGs isolated,
and (3) both runs use the same thread count (OMP_NUM_THREADS=1), so CPU kernels reduce in the same
order.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.training import checkpoint as ckpt
from sbmvtrack.training.logger import LOG_KEYS, LOG_NAME, read_log

CONFIG = str(Path(__file__).resolve().parents[1] / "configs" / "sbmvtrack_tiny.yaml")
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synthetic")
    generate_synthetic(out, n_train=3, n_test=0, seed=0, train_frames=20, workers=1)
    return out / "train"


def train_args(data: Path, run_dir: Path, *extra: str) -> list[str]:
    sets = {
        "data.datasets": f"[{{name: got10k, root: '{data}', split: train}}]",
        "data.pairs_per_epoch": 6, "train.batch_size": 2, "data.num_workers": 0,  # 3 steps per epoch
        "train.epochs": 50, "train.warmup_epochs": 1, "train.log_every": 1,
        "train.ckpt_every_epochs": 1, "train.ckpt_every_minutes": 0,
    }
    args = ["train", CONFIG, "--output", str(run_dir)]
    for key, value in sets.items():
        args += ["--set", f"{key}={value}"]
    for item in extra:
        args += ["--set", item]
    return args


def sbmvtrack(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "sbmvtrack.cli", *args]
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def final_state(run_dir: Path) -> dict:
    return ckpt.load_checkpoint(ckpt.latest_checkpoint(run_dir))


def assert_same_tensors(a: dict, b: dict, what: str) -> None:
    assert a.keys() == b.keys(), what
    for k in a:
        if isinstance(a[k], torch.Tensor):
            assert torch.equal(a[k], b[k]), f"{what}: {k} differs"
        elif isinstance(a[k], dict):
            assert_same_tensors(a[k], b[k], f"{what}.{k}")


def test_sigkill_then_resume_equals_a_straight_run(synthetic, tmp_path):
    n = 6
    straight, killed = tmp_path / "straight", tmp_path / "killed"
    sbmvtrack(*train_args(synthetic, straight, f"train.max_steps={n}"))

    # The same run without max_steps would go on for 150 steps: kill it right after its epoch-1 checkpoint.
    half = ckpt.checkpoint_path(killed, 1, n // 2)
    proc = subprocess.Popen([sys.executable, "-m", "sbmvtrack.cli", *train_args(synthetic, killed)], env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not half.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert ckpt.latest_checkpoint(killed) == half, "the run got past step 4 before the kill"
    assert not (killed / ckpt.FINAL_MODEL).exists()

    resumed = sbmvtrack(*train_args(synthetic, killed, f"train.max_steps={n}"), "--resume")
    assert "ckpt_e0001_s000000003.pt" in json.loads((killed / "summary.json").read_text())["resumed_from"]
    assert "differs in" not in resumed.stderr  # only max_steps changed, which is allowed

    a, b = final_state(straight), final_state(killed)
    assert a["step"] == b["step"] == n
    assert_same_tensors(a["model"], b["model"], "model")
    assert_same_tensors(a["objective"], b["objective"], "objective")
    assert_same_tensors(a["optimizer"]["state"], b["optimizer"]["state"], "optimizer")
    assert a["ranks"][0]["rng"]["torch"].equal(b["ranks"][0]["rng"]["torch"])
    # The log of the killed + resumed run holds each step once, with the straight run's values.
    log_a, log_b = read_log(straight / LOG_NAME), read_log(killed / LOG_NAME)
    assert [r["step"] for r in log_b] == list(range(1, n + 1))
    timings = ("pairs_per_s", "data_s", "step_s")
    for ra, rb in zip(log_a, log_b, strict=True):
        assert {k: v for k, v in ra.items() if k not in timings} == {k: v for k, v in rb.items() if k not in timings}


def test_jsonl_log_has_every_key(synthetic, tmp_path):
    run_dir = tmp_path / "run"
    sbmvtrack(*train_args(synthetic, run_dir, "train.max_steps=2", "loss.mvtm.mode=both"))
    records = read_log(run_dir / LOG_NAME)
    assert [r["step"] for r in records] == [1, 2]
    for record in records:
        missing = set(LOG_KEYS) - set(record)
        assert not missing, missing
        for key in LOG_KEYS:
            assert isinstance(record[key], (int, float)) and math.isfinite(record[key]), (key, record[key])
        assert record["loss"] > 0 and record["pairs_per_s"] > 0 and 0 < record["r_ew"] < 1
        assert record["lr_head"] == pytest.approx(10 * record["lr_backbone"]) or record["lr_head"] == record[
            "lr_backbone"]
        # every term of the full objective (EWSB + MVTM) is live
        for key in ("loss_cls", "loss_giou", "loss_l1", "loss_budget", "loss_sat", "loss_rec", "loss_con"):
            assert record[key] > 0, key
    saved = (run_dir / "config.yaml").read_text()
    assert str(synthetic) in saved and "max_steps: 2" in saved


def test_off_terms_are_logged_as_zero(synthetic, tmp_path):
    run_dir = tmp_path / "run"
    sbmvtrack(*train_args(synthetic, run_dir, "train.max_steps=1", "loss.ewsb.mode='off'",
                          "loss.mvtm.mode='off'"))
    (record,) = read_log(run_dir / LOG_NAME)
    assert set(LOG_KEYS) <= set(record)
    for key in ("loss_ewsb", "loss_budget", "loss_sat", "loss_mvtm", "loss_rec", "loss_con", "r_ew"):
        assert record[key] == 0.0, key
    assert record["loss"] == pytest.approx(record["loss_track"])


def test_torchrun_two_process_gloo_keeps_ranks_identical(synthetic, tmp_path):
    run_dir = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "sbmvtrack.cli", *train_args(synthetic, run_dir, "train.max_steps=4", "train.batch_size=2",
                                              "data.pairs_per_epoch=8")]
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["steps"] == 4
    assert summary["iters_per_epoch"] == 2  # 2 pairs per rank = global batch 4, 8 pairs per epoch in total
    assert summary["batch_size"] == 2 and summary["global_batch"] == 4
    fingerprints = summary["rank_fingerprints"]
    assert len(fingerprints) == 2 and fingerprints[0] == fingerprints[1]
    state = final_state(run_dir)
    assert state["world_size"] == 2 and len(state["ranks"]) == 2
    # The ranks draw different masks / layouts (their own generator streams), yet end with equal weights.
    gens = [r["local_state"]["objective"]["_extra_state"]["generator"] for r in state["ranks"]]
    assert not torch.equal(gens[0], gens[1])
    records = read_log(run_dir / LOG_NAME)
    assert [r["step"] for r in records] == [1, 2, 3, 4] and [r["epoch"] for r in records] == [0, 0, 1, 1]
    model, _ = ckpt.load_inference_model(run_dir)
    assert not any(k.startswith("module.") for k in model.state_dict())


def test_bf16_autocast_training_runs_on_cpu(synthetic: Path, tmp_path: Path) -> None:
    # The AMP path (bf16 autocast) on the only device CI has; fp16 + GradScaler needs CUDA and is refused here.
    run = tmp_path / "bf16"
    sbmvtrack(*train_args(synthetic, run, "train.amp=bf16", "train.max_steps=2"))
    rows = read_log(run / LOG_NAME)
    assert rows and all(math.isfinite(r["loss"]) for r in rows)
    model, _ = ckpt.load_inference_model(run / "model_final.pt")
    assert all(torch.isfinite(p).all() for p in model.parameters())
