"""Training at scale: per-process batch, gradient accumulation, SyncBN and bit-exact resume with
persistent workers (2 processes under gloo, one ``torchrun`` for all of them), host syncs per step,
fp16-style overflow accounting, and the options a GPU user expects (channels-last, compile,
validation, deterministic kernels, the LR rule), each on CPU with the tiny config or a toy network.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torch import nn

from sbmvtrack.data.synthetic import generate_synthetic
from sbmvtrack.data.synthetic.writer import BenchmarkPlan
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import checkpoint as ckpt
from sbmvtrack.training.components import Components
from sbmvtrack.training.distributed import DistInfo
from sbmvtrack.training.logger import LOG_NAME, VAL_LOG_NAME, StepMeter, read_log
from sbmvtrack.training.trainer import Trainer
from tests.training._scale_worker import PerSampleObjective, RandomPairs, factory, tiny

WORKER = Path(__file__).resolve().parent / "_scale_worker.py"
CPU = DistInfo(rank=0, world_size=1, local_rank=0, device=torch.device("cpu"))
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


# ----------------------------------------------------------------------------------------------
# Two processes under gloo
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def two_ranks(tmp_path_factory) -> dict:
    """One torchrun of tests/training/_scale_worker.py (2 CPU processes, ~30 s of CPU time) for the four tests below."""
    root = tmp_path_factory.mktemp("scale")
    generate_synthetic(root / "synthetic", BenchmarkPlan(n_train=3, n_test=0, seed=0, train_frames=20), workers=1)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", str(WORKER),
           str(root / "out"), str(root / "synthetic" / "train")]
    (root / "out").mkdir()
    done = subprocess.run(cmd, env=ENV, capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-4000:]
    results = json.loads((root / "out" / "results.json").read_text())
    assert results["world_size"] == 2
    return results


def test_batch_size_is_per_process_and_the_global_batch_is_logged(two_ranks):
    acc = two_ranks["accumulation"]
    assert acc["loader_batch"] == [8, 16]  # each rank's loader yields train.batch_size pairs
    assert acc["iters_per_epoch"] == [2, 2]  # 64 pairs / (8 x 2 ranks x 2 micro-steps) = 64 / (16 x 2 ranks)
    assert acc["summary_batch_size"] == 8 and acc["summary_global_batch"] == 32 and acc["logged_global_batch"] == 32


def test_two_micro_batches_of_8_give_the_gradient_of_one_batch_of_16(two_ranks):
    acc = two_ranks["accumulation"]
    assert acc["grad_norm"] > 1e-3  # a real gradient, not zeros that would compare equal anyway
    # float64 (the worker's factory): batches of 8 and of 16 run other kernels. Measured 7e-18; a missing
    # 1/accum_steps would be a factor of 2.
    assert acc["max_rel_diff"] < 1e-12


def test_sync_bn_converts_every_batchnorm_matches_one_big_batch_and_trains(two_ranks):
    sync = two_ranks["sync_bn"]
    assert sync["bn_classes"] == {"AllReduceBatchNorm": sync["plain_bn_count"]} and sync["plain_bn_count"] > 20
    # 2 ranks x 4 pairs with synced statistics = 1 process with the 8 pairs (BatchNorm in training mode), in
    # float64. Measured 1.0e-8: AllReduceBatchNorm sums the squares of x.float(), which rounds a float64 x.
    assert sync["grad_norm"] > 1e-3 and sync["max_rel_diff"] < 1e-6
    assert sync["running_stats_max_abs_diff"] < 1e-8  # measured 9e-11
    # the full objective with random layouts (both canvas orientations) trains without a deadlock
    assert sync["steps"] == 2 and sync["nan_steps"] == 0
    assert sync["fingerprints"][0] == sync["fingerprints"][1]
    assert sync["buffer_hashes"][0] == sync["buffer_hashes"][1]  # global statistics: equal running stats


def test_resume_is_bit_exact_with_persistent_workers(two_ranks):
    res = two_ranks["resume"]
    assert res["resumed_from"].endswith("ckpt_e0000_s000000001.pt")  # mid-epoch: the sampler starts part-way
    assert res["steps"] == {"straight": 3, "split": 3, "restarting": 3}
    assert res["equal_to_straight"] == {"straight": True, "split": True, "restarting": True}
    assert res["logs_equal_to_straight"] == {"straight": True, "split": True, "restarting": True}
    assert res["log_steps"]["split"] == [1, 2, 3]  # step 1 before the resume, 2 (end of epoch 0) and 3 after
    # the straight run crossed an epoch with the same worker process: the workers were persistent
    pids = res["worker_pids"]["straight"]
    assert len(pids) == 2 and pids[0] and pids[0] == pids[1]


# ----------------------------------------------------------------------------------------------
# Host syncs: none on a step that does not log
# ----------------------------------------------------------------------------------------------

# Reads of tensors that live on the host in a GPU run too: draws from the objective's CPU generator,
# and the box check the tracking loss makes on host tensors only.
HOST_SIDE = {("rpm.py", "sample_layouts"), ("mvtm.py", "cox_block_masks"), ("tracking.py", "_check_host_boxes")}
READS = ("item", "tolist", "__bool__", "__float__", "__int__", "__index__", "numpy")


def test_no_device_to_host_sync_on_steps_that_do_not_log(tmp_path, monkeypatch):
    cfg = tiny("train.batch_size=2", "data.pairs_per_epoch=12", "train.log_every=3", "train.max_steps=6",
               "model.train_layout=random")
    trainer = Trainer(cfg, tmp_path, factory=factory("real"), info=CPU)
    counts: dict[int, list[str]] = {}
    current = {"step": None}

    def counting(name: str):
        plain = getattr(torch.Tensor, name)

        def read(self, *args, **kwargs):
            if current["step"] is not None:
                caller = sys._getframe(1).f_code
                site = (Path(caller.co_filename).name, caller.co_name)
                if site not in HOST_SIDE:
                    counts.setdefault(current["step"], []).append(f"{name} in {site[0]}:{site[1]}")
            return plain(self, *args, **kwargs)

        return read

    def watched(method):
        def run(*args, **kwargs):
            current["step"] = trainer.step + (1 if method is plain_step else 0)
            try:
                return method(*args, **kwargs)
            finally:
                current["step"] = None

        return run

    plain_step, plain_log = trainer._train_step, trainer._log
    trainer._train_step, trainer._log = watched(plain_step), watched(plain_log)
    for name in READS:
        monkeypatch.setattr(torch.Tensor, name, counting(name))
    summary = trainer.run()
    monkeypatch.undo()
    assert summary["steps"] == 6 and summary["nan_steps"] == 0
    for step in (1, 2, 4, 5):
        assert counts.get(step, []) == [], f"step {step} read the device: {counts[step]}"
    for step in (3, 6):  # the logged steps: one copy of the whole interval
        assert counts[step] == ["tolist in logger.py:read"], counts[step]


# ----------------------------------------------------------------------------------------------
# AMP accounting: overflow steps are not NaN steps
# ----------------------------------------------------------------------------------------------


def test_scaler_overflow_steps_are_counted_apart_and_never_stop_the_run(tmp_path):
    cfg = tiny("train.batch_size=2", "data.pairs_per_epoch=16", "train.max_steps=6", "train.max_nan_steps=1",
               "train.log_every=2", "loss.ewsb.mode='off'", "loss.mvtm.mode='off'")
    class Loud(PerSampleObjective):  # a loss of ~1e4: x 2**127 overflows fp32, x 2**103 does not
        def forward(self, model, batch):
            loss, stats = super().forward(model, batch)
            return 1e4 * loss, stats

    def make(cfg, paths_file, info, batch_per_rank):
        comps = factory()(cfg, paths_file, info, batch_per_rank)
        return Components(comps.model, Loud(), comps.dataset, comps.loader)

    trainer = Trainer(cfg, tmp_path, factory=make, info=CPU)
    # fp16 needs CUDA; a GradScaler on CPU runs the same overflow logic. Each overflow divides the scale by 2**8.
    trainer.scaler = torch.amp.GradScaler("cpu", init_scale=2.0**127, backoff_factor=2.0**-8, growth_interval=1000)
    before = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    summary = trainer.run()  # max_nan_steps=1 would stop at the first NaN step
    assert summary["overflow_steps"] >= 2 and summary["nan_steps"] == 0 and summary["steps"] == 6
    assert trainer.scaler.get_scale() < 2.0**120  # the scaler backed off
    records = read_log(tmp_path / LOG_NAME)
    assert records[-1]["overflow_steps"] == summary["overflow_steps"] and "loss_scale" in records[-1]
    after = trainer.model.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)  # the finite steps did train


def test_step_meter_tells_overflow_from_nan_and_tracks_the_streak():
    meter = StepMeter(torch.device("cpu"))
    vec = meter.stats_vector({"loss": torch.tensor(1.0)})
    t, f = torch.tensor(True), torch.tensor(False)
    norm = torch.tensor(1.0)
    for loss_ok, grads_ok in ((t, f), (f, t), (f, f), (t, f), (f, t), (t, t)):
        meter.add(vec, loss_ok, grads_ok, norm, scaler_enabled=True)
    out = meter.read(CPU, [])
    # overflow: finite loss, non-finite grads; NaN: the loss; the overflow in between keeps the streak
    assert (out["overflow"], out["nan"], out["max_streak"]) == (2, 3, 3)
    assert out["stats"]["loss"] == pytest.approx(1.0)
    meter.add(vec, t, f, norm, scaler_enabled=False)  # without a scaler, bad gradients are a NaN step
    assert meter.read(CPU, [])["nan"] == 1


# ----------------------------------------------------------------------------------------------
# Options
# ----------------------------------------------------------------------------------------------


def first_loss(cfg, tmp_path, name: str, make=None) -> tuple[float, Trainer]:
    trainer = Trainer(cfg, tmp_path / name, factory=make or factory(), info=CPU)
    trainer.run()
    return read_log(tmp_path / name / LOG_NAME)[0]["loss"], trainer


def test_channels_last_trains_to_the_same_loss(tmp_path):
    # float64: NHWC runs other conv kernels, whose float32 rounding can flip a spike at x.5 (see factory).
    base = ("train.batch_size=2", "data.pairs_per_epoch=8", "train.max_steps=2")
    make = factory(dtype=torch.float64)
    plain, _ = first_loss(tiny(*base), tmp_path, "plain", make)
    nhwc, trainer = first_loss(tiny(*base, "train.channels_last=true"), tmp_path, "nhwc", make)
    conv = trainer.model.backbone.downsample1_2.encode_conv.weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    assert nhwc == pytest.approx(plain, rel=1e-6)  # the logged loss is a float32 value


def test_compile_trains_the_tiny_network_with_unchanged_weight_names(tmp_path):
    # backend 'eager': dynamo captures every block's graph but skips code generation, so the test stays
    # cheap; one step, one layout and no recorder keep it to one graph per block.
    base = ("train.batch_size=2", "data.pairs_per_epoch=8", "train.max_steps=1", "loss.ewsb.mode='off'",
            "loss.mvtm.mode='off'")
    plain, _ = first_loss(tiny(*base), tmp_path, "plain")
    torch._dynamo.reset()
    compiled, trainer = first_loss(tiny(*base, "train.compile=true", "train.compile_backend=eager"), tmp_path,
                                   "compiled")
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] >= 10
    assert compiled == pytest.approx(plain, rel=1e-5)
    saved = ckpt.load_checkpoint(tmp_path / "compiled" / ckpt.FINAL_MODEL)["model"]
    assert not any("_orig_mod" in k for k in saved) and saved.keys() == trainer.model.state_dict().keys()
    torch._dynamo.reset()


def test_validation_pass_logs_its_losses_each_epoch_and_leaves_training_unchanged(tmp_path):
    base = ("train.batch_size=2", "data.pairs_per_epoch=4", "train.epochs=2", "train.log_every=1",
            "loss.mvtm.mode='off'")

    def with_val(cfg, paths_file, info, batch_per_rank):
        comps = factory("real")(cfg, paths_file, info, batch_per_rank)
        from sbmvtrack.data.loader import LoaderSettings, build_train_loader

        val = RandomPairs(4, cfg.model.template_size, cfg.model.search_size, seed=7)
        comps.val_loader = build_train_loader(val, LoaderSettings(batch_per_rank, 0, 1, info.rank, info.world_size))
        return comps

    _, plain = first_loss(tiny(*base), tmp_path, "plain", factory("real"))
    _, trainer = first_loss(tiny(*base), tmp_path, "val", with_val)
    val = read_log(tmp_path / "val" / VAL_LOG_NAME)
    assert [(r["epoch"], r["step"], r["pairs"]) for r in val] == [(0, 2, 4), (1, 4, 4)]
    assert all(r["loss"] > 0 and r["loss_track"] > 0 for r in val)
    assert val[0]["loss"] != val[1]["loss"]  # the weights changed in between; the pairs and masks did not
    train_a, train_b = read_log(tmp_path / "plain" / LOG_NAME), read_log(tmp_path / "val" / LOG_NAME)
    assert [r["loss"] for r in train_a] == [r["loss"] for r in train_b]  # no RNG stream was disturbed
    assert trainer.model.training  # back in training mode


def test_validation_from_the_config_builds_its_own_pairs(tmp_path):
    root = tmp_path / "synthetic"
    generate_synthetic(root, BenchmarkPlan(n_train=2, n_test=0, seed=0, train_frames=12), workers=1)
    spec = f"[{{name: got10k, root: '{root / 'train'}', split: train}}]"
    cfg = tiny(f"data.datasets={spec}", f"data.val_datasets={spec}", "data.val_pairs=4", "train.batch_size=2",
               "data.pairs_per_epoch=4", "train.epochs=1", "loss.mvtm.mode='off'")
    summary = Trainer(cfg, tmp_path / "run", info=CPU).run()
    (record,) = read_log(tmp_path / "run" / VAL_LOG_NAME)
    assert record["pairs"] == 4 and record["loss"] > 0 and summary["last_val"]["loss"] == record["loss"]


def test_deterministic_kernels_are_on_for_the_run_only(tmp_path):
    seen = []

    class Probe(PerSampleObjective):
        def forward(self, model, batch):
            seen.append(torch.are_deterministic_algorithms_enabled())
            return super().forward(model, batch)

    def make(cfg, paths_file, info, batch_per_rank):
        comps = factory()(cfg, paths_file, info, batch_per_rank)
        return Components(comps.model, Probe(), comps.dataset, comps.loader)

    before = torch.are_deterministic_algorithms_enabled()
    base = ("train.batch_size=2", "data.pairs_per_epoch=8", "train.max_steps=2")
    a, _ = first_loss(tiny(*base, "train.deterministic=true"), tmp_path, "a", make)
    b, _ = first_loss(tiny(*base, "train.deterministic=true"), tmp_path, "b", make)
    assert seen == [True] * 4 and torch.are_deterministic_algorithms_enabled() == before
    assert a == b


class ToyNet(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.backbone = nn.Linear(4, 4)
        self.head = nn.Linear(4, 1)

    def forward(self, x):
        return self.head(self.backbone(x))


def test_linear_lr_scaling_multiplies_both_rates_by_global_batch_over_base(tmp_path, capsys):
    def make(cfg, paths_file, info, batch_per_rank):
        return Components(ToyNet(), nn.Identity(), RandomPairs(8, 16, 32), torch.utils.data.DataLoader([]))

    cfg = load_config(None, ["train.batch_size=8", "train.accum_steps=2", "train.lr_scaling=linear",
                             "train.lr_base_batch=4", "data.pairs_per_epoch=64", "train.device=cpu",
                             "train.warmup_epochs=0", "train.lr_head=0.001", "train.lr_backbone=0.0001"])
    trainer = Trainer(cfg, tmp_path, factory=make, info=CPU)
    assert trainer.global_batch == 16 and trainer.plan.lr_factor == 4.0
    assert trainer.schedule.group_lrs() == {"backbone": pytest.approx(4e-4), "head": pytest.approx(4e-3)}
    assert "global batch 16" in capsys.readouterr().err
    plain = Trainer(load_config(None, ["train.batch_size=8", "data.pairs_per_epoch=64", "train.device=cpu",
                                       "train.warmup_epochs=0"]), tmp_path / "b", factory=make, info=CPU)
    assert plain.plan.lr_factor == 1.0 and plain.schedule.group_lrs()["head"] == pytest.approx(6e-4)
