"""The release training (configs/sbmvtrack_release.yaml, procedural pairs only): a stopped run resumed from
its checkpoint equals a straight one, bit for bit (so the run is a function of the seed and the step); a
second stage (train.init_from) starts from the first stage's network and refuses another one."""

from __future__ import annotations

import pytest
import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.errors import TrainingError
from sbmvtrack.models import checkpoint as ckpt
from sbmvtrack.training.components import build_components
from sbmvtrack.training.distributed import setup
from sbmvtrack.training.trainer import train

RELEASE = "configs/sbmvtrack_release_first.yaml"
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


def test_a_second_stage_starts_from_every_weight_of_the_first(tmp_path):
    """train.init_from: the network the second stage's first step sees is the first stage's final one."""
    first = tmp_path / "stage1"
    train(_cfg(2), first)
    seen = {}

    def recording_factory(cfg, paths_file, info, batch):
        comps = build_components(cfg, paths_file, info, batch)
        seen.update({k: v.clone() for k, v in comps.model.state_dict().items()})
        return comps

    cfg2 = load_config(RELEASE, overrides=[*SHORT, "train.max_steps=1", f"train.init_from={first}"])
    train(cfg2, tmp_path / "stage2", factory=recording_factory)
    final = torch.load(first / ckpt.FINAL_MODEL, map_location="cpu", weights_only=True)["model"]
    assert seen.keys() == final.keys()
    for k in final:
        assert torch.equal(seen[k], final[k]), k
    fresh = recording_factory(_cfg(1), None, setup("cpu"), 2)  # without init_from: the firing-band init
    assert any(not torch.equal(fresh.model.state_dict()[k], final[k]) for k in final)


def test_a_second_stage_refuses_another_network_naming_the_file(tiny_checkpoint):
    _, _, path = tiny_checkpoint
    cfg = load_config(RELEASE, overrides=[*SHORT, f"train.init_from={path}"])
    with pytest.raises(TrainingError, match=rf"{path.name} holds another network.*model\.embed_dims"):
        build_components(cfg, None, setup("cpu"), 2)


def test_a_second_stage_from_a_missing_checkpoint_names_it(tmp_path):
    cfg = load_config(RELEASE, overrides=[*SHORT, f"train.init_from={tmp_path / 'nowhere.pt'}"])
    with pytest.raises(TrainingError, match=r"train\.init_from: .*nowhere\.pt: no such checkpoint"):
        build_components(cfg, None, setup("cpu"), 2)
