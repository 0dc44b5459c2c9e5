"""The firing-band initialisation: a random-init network fires in every stage after it."""

import pytest
import torch

from sbmvtrack.apps.profile_report import profile_model
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.timing import probe_inputs
from sbmvtrack.models import build_model
from sbmvtrack.models.firing_init import applies, init_firing_band, shift_for_rate

STAGES = {"stage1", "stage2", "stage3", "stage4", "stage5", "head"}


def _random_model(path):
    cfg = load_config(path)
    torch.manual_seed(0)
    return cfg, build_model(cfg.model)


@pytest.mark.parametrize("path", ["configs/sbmvtrack_tiny.yaml", "configs/sbmvtrack_s.yaml", "configs/sbmvtrack.yaml"])
def test_every_stage_fires_on_the_profile_probe_after_the_init(path):
    cfg, model = _random_model(path)
    before = profile_model(cfg, model, runs=0)["stage_firing_rates"]
    assert min(before.values()) == 0.0  # PyTorch's default init: later stages are silent
    init_firing_band(model, probe_inputs(cfg, seed=1))  # calibrated on another probe than the one measured
    after = profile_model(cfg, model, runs=0)["stage_firing_rates"]
    assert set(after) == STAGES
    assert all(rate > 0.05 for rate in after.values()), after


def test_batchnorm_fed_neurons_hit_the_target_on_the_calibration_batch():
    cfg, model = _random_model("configs/sbmvtrack_tiny.yaml")
    rates = init_firing_band(model, probe_inputs(cfg, seed=1), target=0.2)
    # Neurons right after a BatchNorm (e.g. the q/k/v neurons) are placed on the target exactly...
    for name in ("backbone.block3.0.attn.q_spike", "backbone.block3.0.attn.k_spike", "head.score.spikes.0"):
        assert rates[name] == pytest.approx(0.2, abs=0.01), name
    # ...and eval-mode running statistics now equal the calibration batch's statistics.
    bn = model.backbone.block3[0].attn.q_conv[1]
    assert not torch.allclose(bn.running_var, torch.ones_like(bn.running_var))


def test_shift_for_rate_inverts_the_quantizer_mean():
    u = torch.randn(10000, generator=torch.Generator().manual_seed(0))
    for target in (0.05, 0.15, 0.5):
        d = shift_for_rate(u, 4, target)
        assert float(torch.clamp(torch.round(u + d), 0, 4).mean()) / 4 == pytest.approx(target, abs=2e-3)


def test_the_init_is_for_from_scratch_training_only():
    cfg = load_config("configs/sbmvtrack_tiny.yaml")
    assert applies(cfg.model)
    assert not applies(load_config("configs/sbmvtrack_tiny.yaml", ["model.firing_init=false"]).model)
    assert not applies(load_config("configs/sbmvtrack_tiny.yaml", ["model.pretrained=imagenet.pth"]).model)
