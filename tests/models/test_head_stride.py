"""``model.head_stride: 8`` (not in the paper): the head reads the stride-16 search tokens upsampled and a
spiking projection of the backbone's stride-8 search features, for a score map of twice the cells per side.
The same network in training, integer and spike modes, after the inference transform, in the energy
accounting, in a training run and in the online tracker."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn

from sbmvtrack.energy.accounting import layer_table
from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.models import build_model
from sbmvtrack.models.checkpoint import save_inference_model
from sbmvtrack.models.fuse import fuse_for_inference
from sbmvtrack.models.neuron import NILIF
from sbmvtrack.models.rpm import LAYOUTS
from sbmvtrack.training.trainer import train
from tests._ties import assert_layerwise_equal, compare_fed

TINY = "configs/sbmvtrack_tiny.yaml"


def _cfg(*overrides: str):
    return load_config(TINY, ["model.head_stride=8", *overrides])


def _inputs(mc, batch=2, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(batch, 3, n, n, generator=g, dtype=dtype)
            for n in (mc.template_size, mc.template_size, mc.search_size)]


@pytest.fixture(scope="module")
def stride8(calibrated_tiny_model):
    torch.set_num_threads(1)  # a module fixture runs before the suite's per-test thread setting
    cfg = _cfg()
    return cfg, calibrated_tiny_model(cfg)


def test_the_map_has_twice_the_cells_and_the_projection_is_the_only_new_layer(stride8):
    cfg, model = stride8
    with torch.no_grad():
        out = model(*_inputs(cfg.model))
    side = cfg.model.search_size // 8
    for key, channels in (("score_map", 1), ("size_map", 2), ("offset_map", 2)):
        assert out[key].shape == (2, channels, side, side), key
    assert out["features"].keys() == {"z1", "z2", "x"}  # MVTM's region tokens stay at stride 16
    paper = build_model(dataclasses.replace(cfg.model, head_stride=16))
    extra = {k: v.shape for k, v in model.state_dict().items() if k not in paper.state_dict()}
    e1, e3 = cfg.model.embed_dims[1], cfg.model.embed_dims[3]
    assert extra["fine_input.project.0.weight"] == (e3, e1, 1, 1)
    assert all(k.startswith("fine_input.") for k in extra)
    assert paper.state_dict().keys() <= model.state_dict().keys()


@pytest.mark.parametrize("layout", LAYOUTS)
def test_the_stride8_cut_is_the_search_region_whatever_the_layout(layout):
    mc = _cfg().model
    rpm = build_model(mc).rpm
    z1, z2, x = _inputs(mc, batch=1)
    fine_canvas = nn.functional.avg_pool2d(rpm.paste(z1, z2, x, layout), 8)  # one value per stride-8 cell
    got = rpm.cut_region(fine_canvas, layout, "x", scale=2)
    assert torch.allclose(got, nn.functional.avg_pool2d(x, 8), atol=1e-6)


def test_the_head_sees_the_fine_features(stride8):
    """What reaches the head depends on the stride-8 features: zeroing the projection changes the maps,
    and with it zeroed the head input is exactly the upsampled stride-16 tokens."""
    cfg, model = stride8
    inputs = _inputs(cfg.model, batch=1)
    seen = {}
    hook = model.head.register_forward_pre_hook(lambda m, args: seen.__setitem__("x", args[0].clone()))
    try:
        with torch.no_grad():
            ref = model(*inputs)
            with_fine = seen["x"]
            muted = dataclasses.replace(cfg.model)
            quiet = build_model(muted).eval()
            quiet.load_state_dict(model.state_dict())
            nn.init.zeros_(quiet.fine_input.project[1].weight)
            nn.init.zeros_(quiet.fine_input.project[1].bias)
            quiet.head.register_forward_pre_hook(lambda m, args: seen.__setitem__("q", args[0].clone()))
            other = quiet(*inputs)
    finally:
        hook.remove()
    up = nn.functional.interpolate(ref["features"]["x"], scale_factor=2, mode="nearest")
    assert torch.equal(seen["q"], up)
    assert not torch.allclose(with_fine, up)
    assert not torch.equal(ref["score_map"], other["score_map"])


def test_spike_mode_equals_integer_mode(stride8):
    cfg, calibrated = stride8
    model = build_model(cfg.model).double().eval()
    model.load_state_dict(calibrated.state_dict())
    inputs = _inputs(cfg.model, dtype=torch.float64)
    with torch.no_grad():
        ref = model(*inputs)
        model.set_spike_mode(True)
        spk = model(*inputs)
    for key in ("score_map", "size_map", "offset_map", "pred_boxes"):
        assert torch.allclose(ref[key], spk[key], rtol=1e-9, atol=1e-10), key


def test_fused_network_has_the_same_spikes_and_accounting(stride8):
    cfg, model = stride8
    fused = fuse_for_inference(model)
    agreement, ref, got = compare_fed(model, fused, _inputs(cfg.model))
    assert agreement.neurons == sum(isinstance(m, NILIF) for m in model.modules())
    assert_layerwise_equal(agreement)
    for key in ("score_map", "size_map", "offset_map"):
        assert torch.allclose(got[key], ref[key], atol=1e-5), key
    table = {row.name: row for row in layer_table(model)}
    assert layer_table(fused) == layer_table(model)
    project = table["fine_input.project.0"]
    side = cfg.model.search_size // 8
    assert project.fed_by == "fine_input.fine_spike"
    assert project.macs == side * side * cfg.model.embed_dims[1] * cfg.model.embed_dims[3]
    paper = {row.name: row for row in layer_table(build_model(dataclasses.replace(cfg.model, head_stride=16)))}
    first = "head.score.convs.0.0"
    assert table[first].macs == 4 * paper[first].macs  # the head runs on four times the cells


def test_a_training_run_and_the_online_tracker_use_the_finer_map(tmp_path):
    from sbmvtrack.tracking.api import Tracker

    cfg = load_config("configs/sbmvtrack_release_first.yaml",
                      ["model.head_stride=8", "train.batch_size=2", "data.pairs_per_epoch=4", "train.epochs=1",
                       "train.log_every=1", "train.ckpt_every_minutes=0", "train.max_steps=2"])
    summary = train(cfg, tmp_path / "run")
    assert summary["steps"] == 2
    weights = torch.load(summary["model"], map_location="cpu", weights_only=True)
    assert "fine_input.project.0.weight" in weights["model"]
    tracker = Tracker.from_checkpoint(summary["model"])
    frame = np.random.default_rng(0).integers(0, 255, (120, 160, 3), dtype=np.uint8)
    tracker.init(frame, (60.0, 40.0, 24.0, 20.0))
    maps = []
    plain = tracker.online._forward
    tracker.online._forward = lambda x: maps.append(plain(x)) or maps[-1]
    result = tracker.update(frame)
    side = cfg.model.search_size // 8
    assert maps[0]["score_map"].shape[-2:] == (side, side)
    assert len(result.box) == 4 and 0.0 < result.score < 1.0


@pytest.mark.parametrize("value", ["12", "true", "8.0"])
def test_other_strides_are_refused_naming_the_key(value):
    with pytest.raises(ValueError, match="model.head_stride"):
        load_config(TINY, [f"model.head_stride={value}"])


def test_a_stride8_checkpoint_loads_as_the_same_network(tmp_path, stride8):
    from sbmvtrack.models.checkpoint import load_inference_model

    cfg, model = stride8
    path = save_inference_model(tmp_path / "s8.pt", model, cfg)
    loaded, loaded_cfg = load_inference_model(path)
    assert loaded_cfg.model.head_stride == 8
    inputs = _inputs(cfg.model)
    with torch.no_grad():
        assert torch.equal(loaded.eval()(*inputs)["score_map"], model(*inputs)["score_map"])


def test_the_onnx_graph_gives_the_same_spikes_layer_by_layer(stride8, tmp_path):
    """The exported stride-8 graph (its nearest upsample included), run by ONNX Runtime with every neuron an
    output, against the training graph fed those spikes (tests/_ties.py: a tie may round either way)."""
    pytest.importorskip("onnxruntime", reason="the onnx extra is part of `make` installs")
    from sbmvtrack.tracking.onnx_graph import export_onnx, open_session, run_session
    from tests._ties import verify_spikes

    cfg, model = stride8
    inputs = _inputs(cfg.model, batch=1)
    path = export_onnx(fuse_for_inference(model), tmp_path / "s8.onnx", with_spikes=True)
    outs = run_session(open_session(path, threads=1), *inputs)
    spikes = {n.removeprefix("spike:"): v for n, v in outs.items() if n.startswith("spike:")}
    agreement, fed = verify_spikes(model, inputs, spikes)
    assert agreement.neurons == len(spikes) == sum(isinstance(m, NILIF) for m in model.modules())
    assert_layerwise_equal(agreement)
    side = cfg.model.search_size // 8
    assert outs["score_map"].shape == (1, 1, side, side)
    for key in ("score_map", "size_map", "offset_map"):
        assert torch.allclose(fed[key], torch.as_tensor(outs[key]), atol=1e-5), key
