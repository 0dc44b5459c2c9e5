import torch

from sbmvtrack.models.neuron import NILIF, SpikeTrain, quantize


def test_integer_forward_rounds_half_to_even_and_clips():
    u = torch.tensor([-1.0, 0.4, 0.5, 0.6, 1.5, 2.5, 3.7, 4.4, 5.0])
    s = NILIF(levels=4)(u)
    assert torch.equal(s * 4, torch.tensor([0.0, 0.0, 0.0, 1.0, 2.0, 2.0, 4.0, 4.0, 4.0]))


def test_straight_through_gradient_only_inside_range():
    u = torch.tensor([-1.0, 0.0, 0.4, 1.5, 2.5, 4.0, 4.4, 5.0], requires_grad=True)
    NILIF(levels=4)(u).sum().backward()
    # d(k/D)/du = 1/D inside [0, D], 0 outside.
    expected = torch.tensor([0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0]) / 4
    assert torch.allclose(u.grad, expected)


def test_quantize_levels_parameter():
    assert torch.equal(quantize(torch.tensor([7.6, 2.2]), 8), torch.tensor([8.0, 2.0]))


def test_membrane_dynamics_two_timesteps():
    # X = [0.4, 0.4], beta = 0.5: t0 U=0.4 -> k=0, H=0.2; t1 U=0.6 -> k=1.
    n = NILIF(levels=4, timesteps=2, leak=0.5)
    out = n(torch.tensor([[0.4], [0.4]]))
    assert torch.allclose(out.flatten() * 4, torch.tensor([0.0, 1.0]))
    # X = [0.7, 0.7]: t0 U=0.7 -> k=1, H=0.5*(0.7-1)=-0.15; t1 U=0.55 -> k=1.
    out = n(torch.tensor([[0.7], [0.7]]))
    assert torch.allclose(out.flatten() * 4, torch.tensor([1.0, 1.0]))


def test_spike_mode_expands_to_binary_train():
    n = NILIF(levels=4)
    n.spike_mode = True
    train = n(torch.tensor([3.2, 0.1, 9.0]))
    assert isinstance(train, SpikeTrain)
    assert torch.equal(train.spikes.T, torch.tensor([[1.0, 1, 1, 0], [0, 0, 0, 0], [1, 1, 1, 1]]))
    assert torch.allclose(train.to_dense(), torch.tensor([0.75, 0.0, 1.0]))


def test_membrane_and_rounding_run_in_fp32_under_autocast():
    # T = 2: k0 = round(0.5078125) = 1, H = 0.5 * (0.5078125 - 1) = -0.24609375, U1 = H + 2.75 = 2.50390625,
    # which rounds to 3 in fp32; held in bf16 (8 significant bits) U1 would be 2.5 and round (half to even) to 2.
    x = torch.tensor([[0.5078125], [2.75]], dtype=torch.bfloat16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = NILIF(levels=4, timesteps=2, leak=0.5)(x)
    assert out.dtype == torch.bfloat16  # back in the input's dtype: k / 4 is exact in bf16
    assert torch.equal(out.float().flatten() * 4, torch.tensor([1.0, 3.0]))


def _spike_counts(model, inputs, dtype=None, autocast=False) -> dict:
    """Integer activations (0..D) of every neuron for one forward pass."""
    counts, hooks = {}, []
    for name, m in model.named_modules():
        if isinstance(m, NILIF):
            hooks.append(m.register_forward_hook(
                lambda mod, _i, out, name=name: counts.__setitem__(name, (out.double() * mod.levels).round())))
    z, x = (t.to(dtype) if dtype else t for t in inputs)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        model(z, z, x)
    for h in hooks:
        h.remove()
    return counts


def _flip_rate(a: dict, b: dict, names=None) -> float:
    names = list(a) if names is None else names
    return sum(int((a[n] != b[n]).sum()) for n in names) / sum(a[n].numel() for n in names)


def test_bf16_trained_weights_spike_alike_in_fp32_and_bf16_evaluation(tiny_cfg, calibrated_tiny_model):
    """Stated flip rates (fraction of neuron outputs whose integer differs, fp32 vs bf16 evaluation):
    the first neuron layer <= 1 % (measured 0.12 %), the whole network <= 50 % (measured 30 %; the
    first block's five layers: 0.2, 0.3, 1.4, 2.8, 4.9 %), fp32 vs fp64 < 0.01 % (measured 0). The bf16
    error in front of the first neurons is small; every flip then changes the next layer's input, so
    flips compound with depth: bf16 evaluation is *not* spike for spike the fp32 network, and spike
    rates and energy are to be measured in fp32."""
    import copy

    from sbmvtrack.foundation.timing import probe_inputs

    model = calibrated_tiny_model(tiny_cfg).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    g = torch.Generator().manual_seed(1)
    for _ in range(3):  # a few bf16 autocast training steps
        z, x = torch.randn(4, 3, 64, 64, generator=g), torch.randn(4, 3, 128, 128, generator=g)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = model(z, z, x)
            loss = sum(out[k].float().mean() for k in ("score_map", "size_map", "offset_map"))
        loss.backward()
        opt.step()
        opt.zero_grad()
    assert all(p.dtype == torch.float32 for p in model.parameters())
    model.eval()
    z, _, x = probe_inputs(tiny_cfg)
    fp32 = _spike_counts(model, (z, x))
    bf16 = _spike_counts(model, (z, x), autocast=True)
    fp64 = _spike_counts(copy.deepcopy(model).double(), (z, x), dtype=torch.float64)
    first = next(iter(fp32))
    assert first == "backbone.ConvBlock1_1.0.Conv.spike1" and float(fp32[first].mean()) > 0.1  # it does fire
    assert _flip_rate(fp32, bf16, [first]) <= 0.01
    assert 0.0 < _flip_rate(fp32, bf16) <= 0.5
    assert _flip_rate(fp32, fp64) < 1e-4
