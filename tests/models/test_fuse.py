"""The inference transform (models/fuse.py): BN folding, fused NI-LIF, attention layout, channels_last."""

import pytest
import torch
from torch import nn

from sbmvtrack.energy.accounting import SpikeRecorder, layer_table
from sbmvtrack.models.fuse import FusedNILIF, fold_batchnorm, fuse_for_inference
from sbmvtrack.models.layers import SynConv1d, SynConv2d
from sbmvtrack.models.neuron import NILIF
from tests._ties import INPUT_TOL, assert_layerwise_equal, compare_fed

MAPS = ("score_map", "size_map", "offset_map")


def _inputs(cfg, batch=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    t, s = cfg.model.template_size, cfg.model.search_size
    return tuple(torch.randn(batch, 3, n, n, generator=g) for n in (t, t, s))


@pytest.fixture(scope="module")
def calibrated(calibrated_tiny_model):
    from sbmvtrack.foundation.config.loading import load_config

    cfg = load_config("configs/sbmvtrack_tiny.yaml")
    return cfg, calibrated_tiny_model(cfg)


@pytest.mark.parametrize("conv_cls,bn_cls,shape", [(SynConv2d, nn.BatchNorm2d, (2, 6, 9, 7)),
                                                   (SynConv1d, nn.BatchNorm1d, (2, 6, 11))])
def test_fold_batchnorm_equals_conv_then_bn(conv_cls, bn_cls, shape):
    torch.manual_seed(0)
    conv = conv_cls(6, 5, 3, padding=1, bias=False).double()
    bn = bn_cls(5).double().eval()
    bn.running_mean.uniform_(-1, 1)
    bn.running_var.uniform_(0.1, 2)
    bn.weight.data.uniform_(0.5, 2)
    bn.bias.data.uniform_(-1, 1)
    x = torch.randn(*shape, dtype=torch.float64)
    with torch.no_grad():
        ref = bn(conv(x))
        fold_batchnorm(conv, bn)
        got = conv(x)
    assert conv.bias is not None
    assert torch.allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_fused_network_has_no_batchnorm_and_the_same_accounting(calibrated):
    cfg, model = calibrated
    fused = fuse_for_inference(model)
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in fused.modules())
    neurons = [m for m in fused.modules() if isinstance(m, NILIF)]
    assert neurons and all(isinstance(m, FusedNILIF) for m in neurons)
    # The module paths, and so the layer table and the energy accounting, are those of the original.
    assert layer_table(fused) == layer_table(model)
    assert layer_table(fuse_for_inference(model, channels_last=True, precision="bf16")) == layer_table(model)
    # The original is untouched (fuse works on a copy) and can still be trained.
    assert any(isinstance(m, nn.BatchNorm2d) for m in model.modules())
    assert not any(isinstance(m, FusedNILIF) for m in model.modules())
    with pytest.raises(ValueError, match="already fused"):
        fuse_for_inference(fused)


@pytest.mark.parametrize("channels_last", [False, True])
def test_fused_spikes_equal_eager(calibrated, channels_last):
    # Layer by layer (tests/_ties.py): end to end, one tie that rounds the other way on some CPU would
    # change every later layer's input, and how many spikes then differ depends on the CPU, not the code.
    cfg, model = calibrated
    fused = fuse_for_inference(model, channels_last=channels_last)
    flips = []
    for seed in range(2):
        agreement, ref, got = compare_fed(model, fused, _inputs(cfg, seed=seed))
        assert agreement.neurons == sum(isinstance(m, NILIF) for m in model.modules())
        assert_layerwise_equal(agreement)
        flips.append(agreement.flips)
        for key in MAPS:  # the head's last convs, fed the same spikes
            assert torch.allclose(got[key], ref[key], atol=1e-5), key
    print(f"spike flips (channels_last={channels_last}): {flips} of {agreement.elements} per run, "
          f"ties {agreement.ties}, input difference {agreement.max_input_diff:.2g}")


class _OffRounding(FusedNILIF):
    """A neuron that rounds 2e-3 too early: wrong only near x.5, and its input is still right."""

    def forward(self, x):
        return super().forward(x + 2e-3)


@pytest.mark.parametrize("change", ["bias", "rounding"])
def test_layerwise_comparison_detects_a_changed_network(calibrated, change):
    cfg, model = calibrated
    fused = fuse_for_inference(model)
    if change == "bias":
        with torch.no_grad():
            fused.backbone.downsample2.encode_conv.bias += 0.3  # a real change, not a rounding difference
    else:
        fused.backbone.block3[0].attn.q_spike.__class__ = _OffRounding
    agreement, _, _ = compare_fed(model, fused, _inputs(cfg))
    with pytest.raises(AssertionError):
        assert_layerwise_equal(agreement)
    if change == "bias":  # the conv feeds the residual stream: every later neuron's input moves
        assert agreement.max_input_diff > 1e-3 and "backbone.ConvBlock2_1.0.Conv.spike1" in agreement.untied_flips
    else:  # the inputs are right; the one neuron's own rounding is not, and no later layer sees it
        assert agreement.max_input_diff < INPUT_TOL
        assert set(agreement.untied_flips) == {"backbone.block3.0.attn.q_spike"}


def test_fused_network_records_the_same_rates(calibrated):
    cfg, model = calibrated
    fused = fuse_for_inference(model)
    with SpikeRecorder(model) as ref, SpikeRecorder(fused) as got:
        agreement, _, _ = compare_fed(model, fused, _inputs(cfg))
    assert_layerwise_equal(agreement)
    assert set(got.rates()) == set(ref.rates())
    for name, rate in ref.rates().items():
        flips, n = agreement.by_neuron[name]  # each flip at a tie moves the rate by 1 / (D n) <= 1 / n
        assert got.rates()[name] == pytest.approx(rate, abs=1e-7 + flips / n), name


def test_fused_network_with_timesteps(tiny_cfg, calibrated_tiny_model):
    tiny_cfg.model.timesteps = 2  # the membrane carries charge from step to step
    model = calibrated_tiny_model(tiny_cfg)
    fused = fuse_for_inference(model)
    agreement, ref, got = compare_fed(model, fused, _inputs(tiny_cfg, batch=1))
    assert_layerwise_equal(agreement)
    assert torch.allclose(got["score_map"], ref["score_map"], atol=1e-5)


def test_fused_neuron_refuses_spike_mode(calibrated):
    cfg, model = calibrated
    fused = fuse_for_inference(model)
    fused.set_spike_mode(True)
    with pytest.raises(RuntimeError, match="no spike-train mode"):
        with torch.no_grad():
            fused(*_inputs(cfg, batch=1))


def test_bf16_network_runs_and_keeps_fp32_rounding(calibrated):
    # bf16 changes the convs' rounding, so only its structure and output types are checked here;
    # how far it drifts from fp32 is measured (and reported) by benchmarks/bench_speed.py.
    cfg, model = calibrated
    fused = fuse_for_inference(model, channels_last=True, precision="bf16")
    convs = [m for m in fused.modules() if isinstance(m, (SynConv1d, SynConv2d))]
    assert {m.weight.dtype for m in convs} == {torch.bfloat16, torch.float32}
    assert fused.backbone.downsample1_1.encode_conv.weight.dtype == torch.float32  # the stem sees pixels
    with torch.no_grad():
        out = fused(*_inputs(cfg, batch=1))
    assert all(out[k].dtype == torch.float32 and torch.isfinite(out[k]).all() for k in MAPS)
    with pytest.raises(ValueError, match="precision"):
        fuse_for_inference(model, precision="fp16")
