"""The training loop on a small stand-in network and objective (seconds, no real model needed):
NaN skipping and stopping, max_steps, in-process resume equivalence, run-directory safety, logs."""

from __future__ import annotations

import os
import random
import signal

import pytest
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset
from torch.utils.data.distributed import DistributedSampler

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.errors import TrainingError
from sbmvtrack.models import checkpoint as ckpt
from sbmvtrack.training.components import Components
from sbmvtrack.training.distributed import DistInfo
from sbmvtrack.training.logger import LOG_KEYS, LOG_NAME, read_log
from sbmvtrack.training.trainer import Trainer

CPU = DistInfo(rank=0, world_size=1, local_rank=0, device=torch.device("cpu"))


class ToyData(Dataset):
    """Items are a function of (seed, epoch, index), like the real training set."""

    def __init__(self, n: int, seed: int) -> None:
        self.n, self.seed, self.epoch = n, seed, 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        g = torch.Generator().manual_seed(self.seed * 1_000_003 + self.epoch * 10_007 + i)
        x = torch.randn(6, generator=g)
        return {"x": x, "y": x[:2].sum(0, keepdim=True) * 0.5, "index": torch.tensor(i)}


class ToyNet(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.backbone = nn.Sequential(nn.Linear(6, 16), nn.BatchNorm1d(16), nn.ReLU())
        self.head = nn.Linear(16, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.backbone(x))


class ToyObjective(nn.Module):
    """Uses the global torch and python RNGs (like RPM layouts and Cox masks) and owns a parameter."""

    def __init__(self, nan_indices: set[int] | None = None, sigterm_at_call: int | None = None) -> None:
        super().__init__()
        self.proj = nn.Linear(1, 1)  # a training-only parameter, like the MVTM projection head
        self.nan_indices = nan_indices or set()
        self.sigterm_at_call, self.calls = sigterm_at_call, 0

    def forward(self, model: nn.Module, batch: dict) -> tuple[torch.Tensor, dict]:
        self.calls += 1
        if self.calls == self.sigterm_at_call:  # a scheduler pre-empting the job in the middle of a step
            os.kill(os.getpid(), signal.SIGTERM)
        noise = 0.01 * torch.randn_like(batch["x"]) * random.random()
        pred = self.proj(model(batch["x"] + noise))
        loss = ((pred - batch["y"]) ** 2).mean()
        if any(int(i) in self.nan_indices for i in batch["index"]):
            loss = loss * float("nan")
        stats = {k: 0.0 for k in LOG_KEYS if k.startswith("loss_") or k == "r_ew"}
        stats.update(loss=loss.item(), loss_track=loss.item())
        return loss, stats


def toy_factory(nan_indices: set[int] | None = None, sigterm_at_call: int | None = None):
    def factory(cfg, paths_file, info, batch_per_rank):
        data = ToyData(cfg.data.pairs_per_epoch, cfg.train.seed)
        sampler = DistributedSampler(data, num_replicas=info.world_size, rank=info.rank, shuffle=True,
                                     seed=cfg.train.seed, drop_last=True)
        loader = DataLoader(data, batch_size=batch_per_rank, sampler=sampler, drop_last=True)
        return Components(ToyNet(), ToyObjective(nan_indices, sigterm_at_call), data, loader)

    return factory


def toy_cfg(**train):
    sets = [f"train.{k}={v}" for k, v in {"batch_size": 4, "epochs": 3, "log_every": 1, "warmup_epochs": 1,
                                           "lr_drop_epoch": 2, "lr_head": 0.01, "lr_backbone": 0.001,
                                           "grad_clip": 1.0, "ckpt_every_minutes": 0, **train}.items()]
    return load_config(None, [*sets, "data.pairs_per_epoch=16", "name=toy"])


def run(cfg, run_dir, resume=False, factory=None):
    return Trainer(cfg, run_dir, resume=resume, factory=factory or toy_factory(), info=CPU).run()


def weights(run_dir):
    state = ckpt.load_checkpoint(ckpt.latest_checkpoint(run_dir))
    return state["model"], state["objective"], state


def test_runs_to_the_end_and_writes_every_artifact(tmp_path):
    cfg = toy_cfg()
    summary = run(cfg, tmp_path)
    assert load_config(tmp_path / "config.yaml") == cfg  # the resolved config, --set values included
    assert summary["steps"] == 12 and summary["iters_per_epoch"] == 4 and summary["nan_steps"] == 0
    for name in ("config.yaml", "summary.json", LOG_NAME, ckpt.FINAL_MODEL):
        assert (tmp_path / name).is_file(), name
    records = read_log(tmp_path / LOG_NAME)
    assert [r["step"] for r in records] == list(range(1, 13))
    assert all(set(LOG_KEYS) <= set(r) for r in records)
    assert [r["epoch"] for r in records] == [0] * 4 + [1] * 4 + [2] * 4
    # lr: warm-up over epoch 0 (step i uses (i+1)/4), full rate in epoch 1, x0.1 from epoch 2 on.
    assert [round(r["lr_head"], 6) for r in records[:5]] == [0.0025, 0.005, 0.0075, 0.01, 0.01]
    assert records[-1]["lr_head"] == pytest.approx(0.001) and records[-1]["lr_backbone"] == pytest.approx(1e-4)
    final = ckpt.load_checkpoint(tmp_path / ckpt.FINAL_MODEL)
    assert final["format"] == ckpt.INFERENCE_FORMAT and set(final) >= {"model", "config"}
    assert "objective" not in final and "optimizer" not in final
    assert not any(k.startswith("proj") for k in final["model"])
    # ckpt_every_epochs=1: epochs 1, 2 and 3 -> three checkpoints (all kept with keep_checkpoints=3)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == [
        "ckpt_e0001_s000000004.pt", "ckpt_e0002_s000000008.pt", "ckpt_e0003_s000000012.pt"]


def test_checkpoint_holds_every_part_of_the_training_state(tmp_path):
    run(toy_cfg(max_steps=6), tmp_path)
    _, _, state = weights(tmp_path)
    for key in ("model", "objective", "optimizer", "scheduler", "scaler", "ranks", "epoch", "step", "config",
                "data_position"):
        assert key in state, key
    assert state["step"] == 6 and state["data_position"] == {"epoch": 1, "batch": 2}
    assert set(state["ranks"][0]["rng"]) >= {"python", "numpy", "torch"}
    assert state["config"]["train"]["max_steps"] == 6
    assert set(state["objective"]) == {"proj.weight", "proj.bias"}
    assert not any(k.startswith("proj") for k in state["model"])


def test_resume_mid_epoch_is_bit_exact(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    run(toy_cfg(max_steps=10), straight)
    run(toy_cfg(max_steps=5), split)  # stops in the middle of epoch 1 (batch 1 of 4)
    summary = run(toy_cfg(max_steps=10), split, resume=True)
    assert summary["resumed_from"].endswith("ckpt_e0001_s000000005.pt")
    (ma, oa, sa), (mb, ob, sb) = weights(straight), weights(split)
    for a, b in ((ma, mb), (oa, ob)):
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]), k
    exp_avg = [s["exp_avg"] for s in sa["optimizer"]["state"].values()]
    assert all(torch.equal(x, s["exp_avg"]) for x, s in zip(exp_avg, sb["optimizer"]["state"].values(),
                                                                strict=True))
    log_a, log_b = read_log(straight / LOG_NAME), read_log(split / LOG_NAME)
    assert [r["step"] for r in log_b] == list(range(1, 11))
    assert [r["loss"] for r in log_a] == [r["loss"] for r in log_b]


def test_refuses_to_overwrite_a_run_without_resume(tmp_path):
    run(toy_cfg(max_steps=2), tmp_path)
    with pytest.raises(TrainingError, match="--resume"):
        run(toy_cfg(max_steps=4), tmp_path)


def test_nan_steps_are_skipped_and_counted(tmp_path):
    # Every batch holding index 3 has a NaN loss: once per epoch, 3 epochs.
    summary = run(toy_cfg(), tmp_path, factory=toy_factory({3}))
    assert summary["nan_steps"] == 3 and summary["steps"] == 12
    records = read_log(tmp_path / LOG_NAME)
    assert records[-1]["nan_steps"] == 3
    skipped = [r for r in records if r["loss"] is None]
    assert len(skipped) == 3  # those log intervals (log_every=1) had no finite step
    for name, value in weights(tmp_path)[0].items():
        assert torch.isfinite(value.float()).all(), name


def test_repeated_nan_steps_stop_with_a_clear_message(tmp_path):
    with pytest.raises(TrainingError, match=r"3 consecutive steps had a NaN/Inf loss.*max_nan_steps=3"):
        run(toy_cfg(max_nan_steps=3), tmp_path, factory=toy_factory(set(range(16))))


def test_resume_without_checkpoint_starts_fresh(tmp_path):
    summary = run(toy_cfg(max_steps=3), tmp_path, resume=True)
    assert summary["steps"] == 3 and summary["resumed_from"] is None


def test_bad_train_settings_name_the_key(tmp_path):
    # batch_size is per process: 6 pairs x 4 processes = 24 > the 16 pairs of an epoch.
    with pytest.raises(ValueError, match=r"pairs_per_epoch=16 is smaller than the global batch 24 \(train.batch_size"
                                         r"=6 x 4 process\(es\) x train.accum_steps=1\)"):
        Trainer(toy_cfg(batch_size=6), tmp_path, factory=toy_factory(),
                info=DistInfo(rank=0, world_size=4, local_rank=0, device=torch.device("cpu")))
    with pytest.raises(ValueError, match="train.accum_steps' must be >= 1"):  # refused when the config loads
        Trainer(toy_cfg(accum_steps=0), tmp_path, factory=toy_factory(), info=CPU)
    with pytest.raises(ValueError, match="train.lr_scaling' must be one of none, linear"):
        Trainer(toy_cfg(lr_scaling="sqrt"), tmp_path, factory=toy_factory(), info=CPU)
    with pytest.raises(ValueError, match="train.amp='fp16' needs CUDA"):
        Trainer(toy_cfg(amp="fp16"), tmp_path, factory=toy_factory(), info=CPU)


def test_sigterm_saves_a_checkpoint_after_the_step_and_resume_finishes_the_run(tmp_path):
    straight, stopped = tmp_path / "straight", tmp_path / "stopped"
    run(toy_cfg(), straight)
    summary = run(toy_cfg(), stopped, factory=toy_factory(sigterm_at_call=7))
    assert summary["interrupted"] and summary["steps"] == 7
    assert not (stopped / ckpt.FINAL_MODEL).exists()
    assert ckpt.latest_checkpoint(stopped).name == "ckpt_e0001_s000000007.pt"
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is removed again
    summary = run(toy_cfg(), stopped, resume=True)
    assert summary["steps"] == 12 and not summary["interrupted"]
    (ma, _, _), (mb, _, _) = weights(straight), weights(stopped)
    assert all(torch.equal(ma[k], mb[k]) for k in ma)


def test_max_minutes_ends_the_run_with_final_weights_and_resume_continues(tmp_path):
    summary = run(toy_cfg(max_minutes="1.0e-9"), tmp_path)  # the budget is spent after the first step
    assert summary["steps"] == 1 and summary["stop_reason"] == "max_minutes" and not summary["interrupted"]
    assert (tmp_path / ckpt.FINAL_MODEL).is_file()
    assert ckpt.latest_checkpoint(tmp_path).name == "ckpt_e0000_s000000001.pt"
    summary = run(toy_cfg(max_steps=6), tmp_path, resume=True)
    assert summary["steps"] == 6 and summary["stop_reason"] == "max_steps"
    assert ckpt.load_checkpoint(tmp_path / ckpt.FINAL_MODEL)["step"] == 6


def test_resume_with_a_changed_config_warns_naming_the_keys(tmp_path, capsys):
    run(toy_cfg(max_steps=2), tmp_path)
    capsys.readouterr()
    run(toy_cfg(max_steps=3, lr_head=0.02), tmp_path, resume=True)
    err = capsys.readouterr().err
    assert "differs in: train.lr_head" in err and "max_steps" not in err.split("differs in:")[1].splitlines()[0]


def test_bf16_autocast_runs_on_cpu(tmp_path):
    summary = run(toy_cfg(amp="bf16", max_steps=3), tmp_path)
    assert summary["steps"] == 3 and summary["nan_steps"] == 0
    model, _, _ = weights(tmp_path)
    assert all(v.dtype == torch.float32 for k, v in model.items() if v.is_floating_point())  # fp32 master weights
