"""The real trainer on the real tiny network, objective and data pipeline (synthetic data): SIGKILL +
``--resume`` equivalence (the killed and resumed runs as ``sbmvtrack train`` subprocesses, the straight
run they must equal in this process) and a 2-process ``torchrun`` gloo run of ``sbmvtrack train``; the
JSONL log keys, off terms and bf16 autocast in this process.

Bit-exact resume on CPU holds because (1) every random draw of a step comes from state that the
checkpoint holds (global python / numpy / torch RNGs and the objective's own generator, per rank),
(2) data items are a function of (seed, epoch, index) and are fetched with the global RNGs isolated,
and (3) both runs use the same thread count (OMP_NUM_THREADS=1), so CPU kernels reduce in the same
order.

Each run is the smallest that shows its point: 2 pairs per step, 2 steps per epoch, a few steps.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest
import torch

from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import checkpoint as ckpt
from sbmvtrack.training.logger import LOG_KEYS, LOG_NAME, read_log
from sbmvtrack.training.trainer import train

CONFIG = str(Path(__file__).resolve().parents[2] / "configs" / "sbmvtrack_tiny.yaml")
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
STEPS = 4  # the shared run: two epochs of two steps
LR_HEAD, LR_BACKBONE = 2.0e-3, 2.0e-4  # different, so the log shows which group is which


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synthetic")
    generate_synthetic(out, BenchmarkPlan(n_train=2, n_test=0, seed=0, train_frames=12), workers=1)
    return out / "train"


def train_sets(data: Path, *extra: str) -> list[str]:
    """``--set`` values of a small run: 4 pairs per epoch in steps of 2 (2 steps per epoch), the full
    objective (EWSB and MVTM), a checkpoint at every epoch end, a log line at every step."""
    sets = {
        "data.datasets": f"[{{name: got10k, root: '{data}', split: train}}]",
        "data.pairs_per_epoch": 4, "train.batch_size": 2, "data.num_workers": 0,
        "train.epochs": 50, "train.warmup_epochs": 1, "train.log_every": 1,
        "train.lr_head": LR_HEAD, "train.lr_backbone": LR_BACKBONE, "loss.mvtm.mode": "both",
        "train.ckpt_every_epochs": 1, "train.ckpt_every_minutes": 0,
    }
    return [f"{key}={value}" for key, value in sets.items()] + list(extra)


def train_args(data: Path, run_dir: Path, *extra: str) -> list[str]:
    args = ["train", CONFIG, "--output", str(run_dir)]
    for item in train_sets(data, *extra):
        args += ["--set", item]
    return args


def sbmvtrack(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "sbmvtrack.cli", *args]
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def train_here(data: Path, run_dir: Path, *extra: str) -> dict:
    """The same run in this process (no interpreter start-up); returns the summary."""
    return train(load_config(CONFIG, train_sets(data, *extra)), run_dir)


def final_state(run_dir: Path) -> dict:
    return ckpt.load_checkpoint(ckpt.latest_checkpoint(run_dir))


def assert_same_tensors(a: dict, b: dict, what: str) -> None:
    assert a.keys() == b.keys(), what
    for k in a:
        if isinstance(a[k], torch.Tensor):
            assert torch.equal(a[k], b[k]), f"{what}: {k} differs"
        elif isinstance(a[k], dict):
            assert_same_tensors(a[k], b[k], f"{what}.{k}")


@pytest.fixture(scope="module")
def straight(synthetic, tmp_path_factory) -> Path:
    """A run of STEPS steps that nothing stopped (read-only for the tests that share it). It runs in this
    process at the subprocesses' one thread (OMP_NUM_THREADS=1): the killed and resumed runs below are
    `sbmvtrack train` subprocesses, so the comparison still spans two interpreters, one interpreter start
    fewer."""
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        train_here(synthetic, run_dir, f"train.max_steps={STEPS}")
    finally:
        torch.set_num_threads(before)
    return run_dir


# `sbmvtrack train` with a pause after the log line of step PAUSE_AFTER: it prints a line and waits
# to be killed, so the kill lands at one known point whatever the machine's speed.
PAUSING_TRAIN = textwrap.dedent("""
    import signal, sys
    from sbmvtrack import cli
    from sbmvtrack.training.trainer import Trainer

    pause_after, argv = int(sys.argv[1]), sys.argv[2:]
    plain_log = Trainer._log

    def log_then_pause(self, epoch):
        record = plain_log(self, epoch)
        if self.step == pause_after:
            print(f"paused after step {self.step}", flush=True)
            while True:
                signal.pause()
        return record

    Trainer._log = log_then_pause
    sys.exit(cli.main(argv))
""")


def run_until_paused(args: list[str], pause_after: int, stderr_file: Path, timeout: float = 300) -> str:
    """Start ``sbmvtrack`` with ``args``, wait for its pause, SIGKILL it; returns what it printed."""
    with open(stderr_file, "w") as err:
        proc = subprocess.Popen([sys.executable, "-c", PAUSING_TRAIN, str(pause_after), *args], env=ENV,
                                stdout=subprocess.PIPE, stderr=err, text=True)
    watchdog = threading.Timer(timeout, proc.kill)  # a hung run ends the read below, it does not hang the test
    watchdog.start()
    try:
        line = next((out for out in proc.stdout if out.startswith("paused after")), "")
    finally:
        watchdog.cancel()
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    return line


def test_sigkill_then_resume_equals_a_straight_run(synthetic, straight, tmp_path):
    # Killed after step 3: its checkpoint is the epoch-1 one (step 2) and its log holds step 3 as well,
    # which the resumed run must replace.
    killed = tmp_path / "killed"
    line = run_until_paused(train_args(synthetic, killed), 3, tmp_path / "killed.err")
    assert line == "paused after step 3\n", (tmp_path / "killed.err").read_text()[-3000:]
    assert ckpt.latest_checkpoint(killed) == ckpt.checkpoint_path(killed, 1, 2)
    assert [r["step"] for r in read_log(killed / LOG_NAME)] == [1, 2, 3]
    assert not (killed / ckpt.FINAL_MODEL).exists()

    resumed = sbmvtrack(*train_args(synthetic, killed, f"train.max_steps={STEPS}"), "--resume")
    assert json.loads((killed / "summary.json").read_text())["resumed_from"].endswith("ckpt_e0001_s000000002.pt")
    assert "differs in" not in resumed.stderr  # only max_steps changed, which is allowed

    a, b = final_state(straight), final_state(killed)
    assert a["step"] == b["step"] == STEPS
    assert_same_tensors(a["model"], b["model"], "model")
    assert_same_tensors(a["objective"], b["objective"], "objective")
    assert_same_tensors(a["optimizer"]["state"], b["optimizer"]["state"], "optimizer")
    assert a["ranks"][0]["rng"]["torch"].equal(b["ranks"][0]["rng"]["torch"])
    # The log of the killed + resumed run holds each step once, with the straight run's values.
    log_a, log_b = read_log(straight / LOG_NAME), read_log(killed / LOG_NAME)
    assert [r["step"] for r in log_b] == list(range(1, STEPS + 1))
    timings = ("pairs_per_s", "data_s", "step_s")
    for ra, rb in zip(log_a, log_b, strict=True):
        assert {k: v for k, v in ra.items() if k not in timings} == {k: v for k, v in rb.items() if k not in timings}


def test_jsonl_log_has_every_key(synthetic, straight):
    records = read_log(straight / LOG_NAME)
    assert [r["step"] for r in records] == list(range(1, STEPS + 1))
    for record in records:
        missing = set(LOG_KEYS) - set(record)
        assert not missing, missing
        for key in LOG_KEYS:
            assert isinstance(record[key], (int, float)) and math.isfinite(record[key]), (key, record[key])
        assert record["loss"] > 0 and record["pairs_per_s"] > 0 and 0 < record["r_ew"] < 1
        # every term of the full objective (EWSB + MVTM) is live
        for key in ("loss_cls", "loss_giou", "loss_l1", "loss_budget", "loss_sat", "loss_rec", "loss_con"):
            assert record[key] > 0, key
    # Each group at its own base rate, warmed up over epoch 0 (steps 1-2: x0.5, x1), then constant.
    warmup = [0.5, 1.0, 1.0, 1.0]
    assert [r["lr_head"] for r in records] == pytest.approx([LR_HEAD * f for f in warmup])
    assert [r["lr_backbone"] for r in records] == pytest.approx([LR_BACKBONE * f for f in warmup])
    saved = (straight / "config.yaml").read_text()
    assert str(synthetic) in saved and f"max_steps: {STEPS}" in saved


def test_off_terms_are_logged_as_zero(synthetic, tmp_path):
    train_here(synthetic, tmp_path, "train.max_steps=1", "loss.ewsb.mode='off'", "loss.mvtm.mode='off'")
    (record,) = read_log(tmp_path / LOG_NAME)
    assert set(LOG_KEYS) <= set(record)
    for key in ("loss_ewsb", "loss_budget", "loss_sat", "loss_mvtm", "loss_rec", "loss_con"):
        assert record[key] == 0.0, key
    assert record["loss"] == pytest.approx(record["loss_track"]) and record["loss_track"] > 0
    assert 0 < record["r_ew"] < 1  # the rate is measured with EWSB off too (its loss terms are not)


def test_torchrun_two_process_gloo_keeps_ranks_identical(synthetic, tmp_path):
    # 2 ranks x 2 pairs = global batch 4 = one step per epoch: 2 steps cross an epoch boundary.
    run_dir = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "sbmvtrack.cli", *train_args(synthetic, run_dir, "train.max_steps=2", "loss.mvtm.mode='off'")]
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["world_size"] == 2 and summary["steps"] == 2
    assert summary["iters_per_epoch"] == 1  # 2 pairs per rank = global batch 4, 4 pairs per epoch in total
    assert summary["batch_size"] == 2 and summary["global_batch"] == 4
    fingerprints = summary["rank_fingerprints"]
    assert len(fingerprints) == 2 and fingerprints[0] == fingerprints[1]
    state = final_state(run_dir)
    assert state["world_size"] == 2 and len(state["ranks"]) == 2
    # The ranks draw different masks / layouts (their own generator streams), yet end with equal weights.
    gens = [r["local_state"]["objective"]["_extra_state"]["generator"] for r in state["ranks"]]
    assert not torch.equal(gens[0], gens[1])
    records = read_log(run_dir / LOG_NAME)
    assert [r["step"] for r in records] == [1, 2] and [r["epoch"] for r in records] == [0, 1]
    model, _ = ckpt.load_inference_model(run_dir)
    assert not any(k.startswith("module.") for k in model.state_dict())


def test_bf16_autocast_training_runs_on_cpu(synthetic: Path, tmp_path: Path) -> None:
    # The AMP path (bf16 autocast) on the only device CI has; fp16 + GradScaler needs CUDA and is refused here.
    summary = train_here(synthetic, tmp_path, "train.amp=bf16", "train.max_steps=1", "loss.mvtm.mode='off'")
    assert summary["steps"] == 1 and summary["nan_steps"] == 0
    rows = read_log(tmp_path / LOG_NAME)
    assert rows and all(math.isfinite(r["loss"]) for r in rows)
    model, _ = ckpt.load_inference_model(tmp_path / "model_final.pt")
    assert all(p.dtype == torch.float32 and torch.isfinite(p).all() for p in model.parameters())
