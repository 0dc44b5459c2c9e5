import json
import time

import pytest
import torch
from torch import nn

from sbmvtrack.cli import main
from sbmvtrack.foundation.config.schema import ModelConfig
from sbmvtrack.models import WeightsError, build_model
from sbmvtrack.models.espikeformer import espikeformer_5m, load_official_checkpoint
from sbmvtrack.models.rpm import LAYOUTS, STRIDE


def _activate(model: nn.Module, seed: int = 0) -> None:
    """Random BN statistics so that neurons fire at a useful rate (freshly built BN barely spikes)."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, (nn.BatchNorm1d, nn.BatchNorm2d)):
            m.weight.data = 0.5 + 2.5 * torch.rand(m.weight.shape, generator=g, dtype=m.weight.dtype)
            m.bias.data = 1.5 * torch.rand(m.bias.shape, generator=g, dtype=m.bias.dtype) - 0.3
            m.running_var.data = 0.2 + torch.rand(m.running_var.shape, generator=g, dtype=m.running_var.dtype)


def _inputs(cfg, batch=2, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    t, s = cfg.template_size, cfg.search_size
    return [torch.randn(batch, 3, n, n, generator=g, dtype=dtype) for n in (t, t, s)]


def test_spike_mode_equals_integer_mode_on_full_model(tiny_cfg):
    # float64: in float32 the two summation orders can differ by one ulp and flip a value on a .5 edge.
    model = build_model(tiny_cfg.model).double().eval()
    _activate(model)
    z1, z2, x = _inputs(tiny_cfg.model, dtype=torch.float64)
    from sbmvtrack.energy.accounting import SpikeRecorder

    with torch.no_grad(), SpikeRecorder(model) as rec:
        ref = model(z1, z2, x)
    rates = rec.rates()
    assert sum(rates.values()) / len(rates) > 0.05, "test is only meaningful if neurons actually fire"
    model.set_spike_mode(True)
    with torch.no_grad():
        spk = model(z1, z2, x)
    for key in ("score_map", "size_map", "offset_map", "pred_boxes"):
        assert torch.allclose(ref[key], spk[key], rtol=1e-9, atol=1e-10), key
    for region in ("z1", "z2", "x"):
        assert torch.allclose(ref["features"][region], spk["features"][region], rtol=1e-9, atol=1e-9)


def test_official_checkpoint_round_trip(tmp_path):
    src = espikeformer_5m()
    state = src.state_dict()
    for key in ("downsample1_1.encode_conv.weight", "ConvBlock1_1.0.Conv.pwconv1.0.weight",
                "block3.0.attn.q_conv.0.weight", "block4.1.mlp.fc2_bn.weight"):
        assert key in state
    state = {k: torch.randn_like(v) if v.is_floating_point() else v for k, v in state.items()}
    state["head.weight"] = torch.zeros(1000, 192)
    state["head.bias"] = torch.zeros(1000)
    path = tmp_path / "e_spikeformer_5m_1x4.pth"
    torch.save({"model": state, "epoch": 199}, path)
    dst = espikeformer_5m()
    report = load_official_checkpoint(dst, path)
    assert report.missing == [] and report.unexpected == []
    assert report.dropped == ["head.bias", "head.weight"]
    for k, v in dst.state_dict().items():
        assert torch.equal(v, state[k]), k


def test_checkpoint_loader_reports_missing_and_unexpected(tmp_path):
    state = espikeformer_5m().state_dict()
    state.pop("block4.1.mlp.fc2_bn.weight")
    state["block9.0.extra"] = torch.zeros(1)
    path = tmp_path / "ckpt.pth"
    torch.save({"model": state}, path)
    named = r"1 missing: block4\.1\.mlp\.fc2_bn\.weight; 1 unexpected: block9\.0\.extra"
    with pytest.raises(WeightsError, match=named):
        load_official_checkpoint(espikeformer_5m(), path)  # strict unless asked otherwise
    report = load_official_checkpoint(espikeformer_5m(), path, strict=False)
    assert report.missing == ["block4.1.mlp.fc2_bn.weight"]
    assert report.unexpected == ["block9.0.extra"]


def test_backbone_runs_on_plain_image_and_returns_stage_features():
    feats = espikeformer_5m()(torch.zeros(1, 3, 64, 96)).shape
    assert feats == (1, 192, 4, 6)
    stages = espikeformer_5m().forward_stage_outputs(torch.zeros(1, 3, 64, 64))
    assert [f.shape[1:] for f in stages] == [(16, 32, 32), (32, 16, 16), (64, 8, 8), (128, 4, 4), (192, 4, 4)]


@pytest.mark.parametrize("layout", LAYOUTS)
def test_rpm_paste_and_cut_keep_each_region(tiny_cfg, layout):
    rpm = build_model(tiny_cfg.model).rpm
    z1, z2, x = _inputs(tiny_cfg.model, batch=1)
    canvas = rpm.paste(z1, z2, x, layout)
    tokens = nn.functional.avg_pool2d(canvas, STRIDE)  # one value per token position
    cut = rpm.cut(tokens, layout)
    for region, img in (("z1", z1), ("z2", z2), ("x", x)):
        assert torch.allclose(cut[region], nn.functional.avg_pool2d(img, STRIDE), atol=1e-6), region
    assert tokens.shape[2] * tokens.shape[3] == 2 * rpm.t**2 + rpm.s**2


@pytest.mark.parametrize("layout", LAYOUTS)
def test_search_tokens_reach_the_head_whatever_the_layout(tiny_cfg, layout):
    model = build_model(tiny_cfg.model).eval()
    _activate(model)
    z1, z2, x = _inputs(tiny_cfg.model, batch=1)
    seen = {}
    hook = model.head.register_forward_pre_hook(lambda m, args: seen.setdefault("x", args[0].clone()))
    with torch.no_grad():
        out = model(z1, z2, x, layouts=[layout])
        hook.remove()
        assert torch.equal(seen["x"], out["features"]["x"])
        # What reaches the head follows the search image: a different search image changes it.
        other = model(z1, z2, torch.flip(x, dims=[3]), layouts=[layout])
    assert not torch.allclose(out["features"]["x"], other["features"]["x"])


def test_training_mixes_layouts_per_sample_and_keeps_sample_order(tiny_cfg):
    # float64: a batch of 3 and a batch of 1 run different conv kernels (which ones depends on the CPU),
    # and in float32 their ulp-level difference can round a pre-activation at x.5 the other way.
    torch.manual_seed(0)
    model = build_model(tiny_cfg.model).double().eval()
    _activate(model)
    z1, z2, x = _inputs(tiny_cfg.model, batch=3, dtype=torch.float64)
    layouts = ["column_left", "row_top", "column_right_swap"]  # grouped by orientation: 0, 2 | 1
    with torch.no_grad():
        mixed = model(z1, z2, x, layouts=layouts)
        for i, name in enumerate(layouts):
            single = model(z1[i : i + 1], z2[i : i + 1], x[i : i + 1], layouts=[name])
            for key in ("score_map", "size_map", "offset_map"):
                assert torch.allclose(mixed[key][i], single[key][0], rtol=1e-9, atol=1e-10), (name, key)
    model.train()
    assert len(set(model.sample_layouts(64, torch.Generator().manual_seed(0)))) > 1
    model.eval()
    assert set(model.sample_layouts(4)) == {"column_left"}


def test_gradients_reach_every_parameter(tiny_cfg):
    model = build_model(tiny_cfg.model).train()
    _activate(model)
    out = model(*_inputs(tiny_cfg.model, batch=2))
    loss = out["score_map"].mean() + out["size_map"].mean() + out["offset_map"].mean()
    loss = loss + sum(f.mean() for f in out["features"].values())
    loss.backward()
    no_grad = [n for n, p in model.named_parameters() if p.grad is None]
    assert no_grad == []


def test_rpm_rejects_bad_sizes():
    with pytest.raises(ValueError, match="multiples of 16"):
        build_model(ModelConfig(embed_dims=[16, 32, 64, 96], template_size=72, search_size=144))
    with pytest.raises(ValueError, match="2 \\* template_size"):
        build_model(ModelConfig(embed_dims=[16, 32, 64, 96], template_size=64, search_size=192))


@pytest.mark.parametrize("config,expected", [("configs/sbmvtrack.yaml", 12.6e6), ("configs/sbmvtrack_s.yaml", 7.4e6)])
def test_profile_parameter_counts_match_the_paper(capsys, config, expected):
    assert main(["profile", config, "--json", "--runs", "0"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert abs(report["params_total"] - expected) <= 0.15e6
    assert report["params_total"] == report["params_backbone"] + report["params_head"] + report["params_embeddings"]


def test_profile_json_keys_and_latency(capsys):
    start = time.perf_counter()
    assert main(["profile", "configs/sbmvtrack_tiny.yaml", "--json", "--runs", "2"]) == 0
    wall_ms = 1e3 * (time.perf_counter() - start)
    report = json.loads(capsys.readouterr().out)
    for key in ("params_total", "params_backbone", "params_head", "macs_total", "energy_mj", "avg_firing_rate",
                "layers"):
        assert key in report
    assert {"name", "macs", "firing_rate", "energy_mj"} <= set(report["layers"][0])
    assert sum(layer["macs"] for layer in report["layers"]) == report["macs_total"]
    assert abs(sum(layer["energy_mj"] for layer in report["layers"]) - report["energy_mj"]) < 1e-9
    latency = report["model_latency"]
    assert latency["runs"] == 2  # the --runs asked for, each one timed
    assert latency["median_ms"] == pytest.approx(latency["mean_ms"])  # the median of two runs is their mean
    assert 0 < latency["mean_ms"] <= latency["p95_ms"]  # p95 of two runs: the slower one
    assert latency["runs"] * latency["mean_ms"] < wall_ms  # milliseconds, measured inside this call
    assert report["model_fps"] == pytest.approx(1e3 / latency["median_ms"])
    # the random init follows train.seed: the same rates and energy again, other ones for another seed
    assert main(["profile", "configs/sbmvtrack_tiny.yaml", "--json", "--runs", "0", "--tracking-frames", "0"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert (again["energy_mj"], again["avg_firing_rate"]) == (report["energy_mj"], report["avg_firing_rate"])
    assert main(["profile", "configs/sbmvtrack_tiny.yaml", "--json", "--runs", "0", "--tracking-frames", "0",
                 "--set", "train.seed=7"]) == 0
    assert json.loads(capsys.readouterr().out)["energy_mj"] != report["energy_mj"]


def test_rpm_geometry_covers_exactly_the_config_layout_names():
    from sbmvtrack.foundation.config.schema import RPM_LAYOUTS
    from sbmvtrack.models.rpm import _placements

    assert tuple(_placements(1, 2)) == RPM_LAYOUTS


@pytest.mark.parametrize("std", [0.02, 1.0])
def test_rpm_embeddings_start_at_the_configured_scale(tiny_cfg, std):
    import dataclasses

    torch.manual_seed(0)
    rpm = build_model(dataclasses.replace(tiny_cfg.model, embedding_init_std=std)).rpm
    values = torch.cat([p.detach().flatten() for p in (rpm.pos_search, rpm.pos_template, rpm.type_embed)])
    assert 0.8 * std < float(values.std()) < 1.05 * std  # truncated at +-2 (absolute): under std at 1.0
