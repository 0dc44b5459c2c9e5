"""The paper's LR schedule (5-epoch linear warm-up, x0.1 at epoch 240) for both groups, and the two
optimizer groups on the real network + objective."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.losses.objective import build_objective
from sbmvtrack.models import build_model
from sbmvtrack.training.optim import build_optimizer, build_param_groups
from sbmvtrack.training.schedule import WarmupStepSchedule, lr_factor, step_factor

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


@pytest.mark.parametrize(("epoch", "head", "backbone"), [
    (0.0, 0.0, 0.0),
    (2.5, 3e-4, 3e-5),
    (5.0, 6e-4, 6e-5),
    (239.0, 6e-4, 6e-5),
    (239.99, 6e-4, 6e-5),
    (240.0, 6e-5, 6e-6),
    (299.5, 6e-5, 6e-6),
])
def test_paper_schedule_values(epoch, head, backbone):
    t = load_config(CONFIGS / "sbmvtrack.yaml").train
    f = lr_factor(epoch, t.warmup_epochs, t.lr_drop_epoch, t.lr_gamma)
    assert t.lr_head * f == pytest.approx(head, rel=1e-12, abs=1e-15)
    assert t.lr_backbone * f == pytest.approx(backbone, rel=1e-12, abs=1e-15)


def test_per_iteration_schedule_on_a_real_optimizer():
    cfg = load_config(CONFIGS / "sbmvtrack.yaml")
    ipe = cfg.data.pairs_per_epoch // cfg.train.batch_size  # 3750 steps per epoch
    model = torch.nn.ModuleDict({"backbone": torch.nn.Linear(2, 2), "head": torch.nn.Linear(2, 1)})
    opt = build_optimizer(model, None, cfg.train)
    sched = WarmupStepSchedule(opt, ipe, cfg.train.warmup_epochs, cfg.train.lr_drop_epoch, cfg.train.lr_gamma)

    def lrs(step):
        sched.apply(step)
        got = sched.group_lrs()
        return got["head"], got["backbone"]

    assert lrs(0) == pytest.approx((6e-4 / (5 * ipe), 6e-5 / (5 * ipe)))  # never a zero first step
    assert lrs(int(2.5 * ipe) - 1) == pytest.approx((3e-4, 3e-5))  # the step that ends at epoch 2.5
    assert lrs(5 * ipe - 1) == pytest.approx((6e-4, 6e-5))  # warm-up done at the end of epoch 4
    assert lrs(239 * ipe) == pytest.approx((6e-4, 6e-5))
    assert lrs(240 * ipe - 1) == pytest.approx((6e-4, 6e-5))  # last step of epoch 239
    assert lrs(240 * ipe) == pytest.approx((6e-5, 6e-6))  # first step of epoch 240
    factors = [step_factor(i, ipe, 5, 240, 0.1) for i in range(0, 5 * ipe, 97)]
    assert all(b > a for a, b in zip(factors, factors[1:], strict=False))  # linear, strictly rising
    state = sched.state_dict()
    other = WarmupStepSchedule(build_optimizer(model, None, cfg.train), ipe, 5, 240, 0.1)
    other.load_state_dict(state)
    assert other.group_lrs() == sched.group_lrs()
    with pytest.raises(ValueError, match="iterations per epoch"):
        WarmupStepSchedule(build_optimizer(model, None, cfg.train), ipe + 1, 5, 240, 0.1).load_state_dict(state)


def test_no_warmup_means_full_rate_from_the_start():
    assert lr_factor(0.0, 0.0, 240, 0.1) == 1.0
    assert step_factor(0, 10, 0.0, 240, 0.1) == 1.0


def test_every_backbone_parameter_is_in_the_backbone_group():
    cfg = load_config(CONFIGS / "sbmvtrack_tiny.yaml", ["loss.mvtm.mode=both"])  # with the projection head
    model = build_model(cfg.model)
    objective = build_objective(cfg.loss, model)
    groups = {g["name"]: g for g in build_param_groups(model, objective, 1e-3, 1e-4)}
    assert set(groups) == {"backbone", "head"}
    assert groups["backbone"]["lr"] == 1e-4 and groups["head"]["lr"] == 1e-3
    backbone_ids = {id(p) for p in groups["backbone"]["params"]}
    head_ids = {id(p) for p in groups["head"]["params"]}
    assert not backbone_ids & head_ids
    for name, p in model.named_parameters():
        assert (id(p) in backbone_ids) == name.startswith("backbone."), name
    assert {id(p) for p in model.backbone.parameters()} == backbone_ids
    objective_params = list(objective.parameters())
    assert objective_params, "the MVTM projection head should have parameters"
    assert all(id(p) in head_ids for p in objective_params)
    n_all = sum(1 for _ in model.parameters()) + len(objective_params)
    assert len(backbone_ids) + len(head_ids) == n_all
