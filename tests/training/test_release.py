"""The release training (configs/sbmvtrack_release.yaml, procedural pairs only): a stopped run resumed from
its checkpoint equals a straight one, bit for bit (so the run is a function of the seed and the step)."""

from __future__ import annotations

import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import checkpoint as ckpt
from sbmvtrack.training.trainer import train

RELEASE = "configs/sbmvtrack_release.yaml"
# a few small steps of the release recipe: its network, data and schedule, a smaller batch
SHORT = ["train.batch_size=2", "data.pairs_per_epoch=6", "train.epochs=2", "train.lr_drop_epoch=1",
         "train.log_every=1", "train.ckpt_every_minutes=0"]


def _cfg(max_steps: int):
    return load_config(RELEASE, overrides=[*SHORT, f"train.max_steps={max_steps}"])


def _weights(run_dir):
    return torch.load(ckpt.latest_checkpoint(run_dir), map_location="cpu", weights_only=True)["model"]


def test_release_training_resumed_mid_epoch_equals_a_straight_run(tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    train(_cfg(4), straight)
    train(_cfg(2), split)  # stops in the middle of epoch 0 (3 steps an epoch)
    summary = train(_cfg(4), split, resume=True)
    assert summary["resumed_from"].endswith("ckpt_e0000_s000000002.pt")
    a, c = _weights(straight), _weights(split)
    assert a.keys() == c.keys()
    for k in a:
        assert torch.equal(a[k], c[k]), k
    first = torch.load(ckpt.list_checkpoints(split)[0], map_location="cpu", weights_only=True)["model"]
    assert any(not torch.equal(first[k], a[k]) for k in a)  # the resumed steps did change the weights
