import pytest
import torch

from sbmvtrack.energy.accounting import LayerCost, SpikeRecorder, layer_table, neuron_costs
from sbmvtrack.energy.formula import estimate_energy
from sbmvtrack.models import build_model


def test_energy_formula_on_a_hand_computed_two_layer_example():
    table = [LayerCost("stem", None, 1000, "conv2d"), LayerCost("conv", "n1", 2000, "conv2d")]
    est = estimate_energy(table, {"n1": 0.25}, e_mac_pj=4.6, e_ac_pj=0.9, levels=4, timesteps=1)
    # 4.6 pJ * 1000 + 0.9 pJ * (1 * 4 * 0.25 * 2000) = 4600 + 1800 = 6400 pJ
    assert est.energy_mj == pytest.approx(6400e-9)
    assert est.mac_energy_mj == pytest.approx(4600e-9)
    assert est.dense_ann_mj == pytest.approx(4.6 * 3000 * 1e-9)
    est2 = estimate_energy(table, {"n1": 0.25}, levels=4, timesteps=2)
    assert est2.ac_energy_mj == pytest.approx(3600e-9)
    with pytest.raises(KeyError, match="n1"):
        estimate_energy(table, {})


def test_layer_table_macs_match_hand_formulas(tiny_cfg):
    model = build_model(tiny_cfg.model)
    table = {row.name: row for row in layer_table(model)}
    t, s = tiny_cfg.model.template_size, tiny_cfg.model.search_size
    h, w = s, t + s  # eval canvas (column layout)
    e0, _, e2, _ = tiny_cfg.model.embed_dims
    stem = table["backbone.downsample1_1.encode_conv"]
    assert stem.fed_by is None and stem.macs == 7 * 7 * 3 * (e0 // 2) * (h // 2) * (w // 2)
    dw = table["backbone.ConvBlock1_1.0.Conv.dwconv.0"]
    assert dw.macs == 7 * 7 * 1 * (2 * e0 // 2) * (h // 2) * (w // 2)
    assert dw.fed_by == "backbone.ConvBlock1_1.0.Conv.spike2"
    n_tok = (h // 16) * (w // 16)
    kv = table["backbone.block3.0.attn.kv_product"]
    assert kv.macs == n_tok * e2 * 4 * e2 // 8 and kv.fed_by == "backbone.block3.0.attn.k_spike"
    head_first = table["head.score.convs.0.0"]
    assert head_first.fed_by == "head.input_spike"
    only_stem = [r for r in table.values() if r.fed_by is None]
    assert [r.name for r in only_stem] == ["backbone.downsample1_1.encode_conv"]


def test_recorder_rates_and_costs_cover_the_same_neurons(tiny_cfg):
    model = build_model(tiny_cfg.model).eval()
    costs = neuron_costs(layer_table(model))
    z = torch.randn(1, 3, 64, 64)
    with torch.no_grad(), SpikeRecorder(model) as rec:
        model(z, z, torch.randn(1, 3, 128, 128))
    rates = rec.rates()
    assert set(costs) <= set(rates)
    assert all(0.0 <= r <= 1.0 for r in rates.values())


def test_differentiable_recorder_gives_gradients_and_stats(tiny_cfg):
    model = build_model(tiny_cfg.model).train()
    z = torch.randn(2, 3, 64, 64)
    with SpikeRecorder(model, differentiable=True, stats={"sat": lambda s: torch.sigmoid(10 * (s - 0.9))}) as rec:
        model(z, z, torch.randn(2, 3, 128, 128))
    rates = rec.rates()
    total = sum(rates.values())
    assert total.requires_grad
    total.backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.backbone.parameters())
    sat = rec.stat("sat")
    assert set(sat) == set(rates)
    # sigmoid(10 * (S - 0.9)) lies between its values at S = 0 and S = 1.
    lo, hi = torch.sigmoid(torch.tensor(-9.0)).item(), torch.sigmoid(torch.tensor(1.0)).item()
    assert all(lo - 1e-6 <= float(v.detach()) <= hi + 1e-6 for v in sat.values())


def test_recorder_cannot_nest(tiny_cfg):
    model = build_model(tiny_cfg.model)
    with SpikeRecorder(model), pytest.raises(RuntimeError, match="already attached"), SpikeRecorder(model):
        pass
