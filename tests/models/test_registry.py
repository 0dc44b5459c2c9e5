"""The model registry (models/registry.py) and strict weight loading (models/weights.py, checkpoint.py)."""

from pathlib import Path

import pytest
import torch

from sbmvtrack.foundation.config.loading import derive, load_config
from sbmvtrack.models import WeightsError, build_model, create_model, list_models
from sbmvtrack.models.checkpoint import CheckpointError, load_checkpoint, load_inference_model, save_inference_model
from sbmvtrack.models.registry import BACKBONE_OF, model_config

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
TRACKERS = ["sbmvtrack", "sbmvtrack_release", "sbmvtrack_s", "sbmvtrack_tiny"]
DROPPED = "backbone.block3.0.attn.q_conv.0.weight"


def _params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def _shapes(model: torch.nn.Module) -> dict[str, tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in model.state_dict().items()}


@pytest.fixture
def tiny_checkpoint(tmp_path):
    """A saved tiny network (the project's inference format) and its weights."""
    cfg = load_config(CONFIGS / "sbmvtrack_tiny.yaml")
    torch.manual_seed(0)
    model = build_model(cfg.model)
    return save_inference_model(tmp_path / "model_final.pt", model, cfg), cfg, model.state_dict()


def _edited(path: Path, drop: list[str] = (), add: dict | None = None) -> Path:
    blob = torch.load(path, weights_only=True)
    for key in drop:
        del blob["model"][key]
    blob["model"].update(add or {})
    out = path.with_name("edited.pt")
    torch.save(blob, out)
    return out


def test_the_registry_lists_the_trackers_and_the_backbones():
    assert list_models() == ["espikeformer_10m", "espikeformer_5m", *TRACKERS]


@pytest.mark.parametrize("name", TRACKERS)
def test_each_registered_config_is_the_model_section_of_its_config_file(name):
    assert model_config(name) == load_config(CONFIGS / f"{name}.yaml").model


@pytest.mark.parametrize("name,params", [("sbmvtrack", 12_668_709), ("sbmvtrack_s", 7_446_757)])
def test_a_registered_tracker_is_the_network_of_its_config_file(name, params):
    model = create_model(name)
    from_file = build_model(load_config(CONFIGS / f"{name}.yaml").model)
    assert _params(model) == _params(from_file) == params
    assert _shapes(model) == _shapes(from_file)
    # its backbone is the registered E-SpikeFormer, so that one's ImageNet checkpoint loads into it
    assert _shapes(model.backbone) == _shapes(create_model(BACKBONE_OF[name]))


def test_an_unknown_name_fails_listing_the_known_ones():
    with pytest.raises(ValueError, match="unknown model 'sbmvtrack_xl' .known: espikeformer_10m, .*sbmvtrack_tiny"):
        create_model("sbmvtrack_xl")


def test_overrides_are_checked_config_fields():
    assert create_model("sbmvtrack_tiny", timesteps=2).cfg.timesteps == 2
    with pytest.raises(Exception, match="model.num_heads"):
        create_model("sbmvtrack_tiny", num_heads=7)


def test_pretrained_loads_a_tracker_checkpoint(tiny_checkpoint):
    path, _, weights = tiny_checkpoint
    model = create_model("sbmvtrack_tiny", pretrained=path)
    assert all(torch.equal(model.state_dict()[k], v) for k, v in weights.items())
    assert model.load_report.complete


def test_a_missing_key_is_named(tiny_checkpoint):
    path, _, _ = tiny_checkpoint
    bad = _edited(path, drop=[DROPPED])
    with pytest.raises(WeightsError, match=rf"edited\.pt: weights do not match the network \(1 missing: {DROPPED}\)"):
        create_model("sbmvtrack_tiny", pretrained=bad)
    # the inference loader names it as well
    with pytest.raises(CheckpointError, match=f"1 missing: {DROPPED}"):
        load_inference_model(bad)


def test_an_unexpected_key_is_named_and_many_are_counted(tiny_checkpoint):
    path, _, _ = tiny_checkpoint
    extra = {f"backbone.extra{i}": torch.zeros(1) for i in range(7)}
    with pytest.raises(WeightsError, match=r"7 unexpected: backbone\.extra0, .*backbone\.extra4 and 2 more\)"):
        create_model("sbmvtrack_tiny", pretrained=_edited(path, add=extra))


def test_a_partial_load_needs_the_flag_and_reports_the_keys(tiny_checkpoint):
    path, _, weights = tiny_checkpoint
    bad = _edited(path, drop=[DROPPED], add={"backbone.extra": torch.zeros(1)})
    torch.manual_seed(1)
    model = create_model("sbmvtrack_tiny", pretrained=bad, strict=False)
    assert model.load_report.missing == [DROPPED] and model.load_report.unexpected == ["backbone.extra"]
    assert all(torch.equal(model.state_dict()[k], v) for k, v in weights.items() if k != DROPPED)
    assert not torch.equal(model.state_dict()[DROPPED], weights[DROPPED])  # left as initialized
    loaded, _ = load_inference_model(bad, strict=False)
    assert torch.equal(loaded.state_dict()["backbone.downsample2.encode_conv.weight"],
                       weights["backbone.downsample2.encode_conv.weight"])


def test_a_wrongly_shaped_tensor_is_named(tiny_checkpoint):
    path, _, _ = tiny_checkpoint
    bad = _edited(path, add={"head.score.out.bias": torch.zeros(3)})
    with pytest.raises(WeightsError, match=r"head\.score\.out\.bias: \(3,\) in the file, \(1,\) here"):
        create_model("sbmvtrack_tiny", pretrained=bad)


def test_the_imagenet_backbone_loads_by_its_own_key_names(tmp_path):
    cfg = model_config("sbmvtrack_tiny")
    source = build_model(cfg).backbone
    state = {k: torch.randn_like(v) if v.is_floating_point() else v for k, v in source.state_dict().items()}
    state.update({"head.weight": torch.zeros(10, 96), "head.bias": torch.zeros(10)})  # the classifier: dropped
    torch.save({"model": state}, tmp_path / "imagenet.pth")
    model = build_model(derive(cfg, {"pretrained": str(tmp_path / "imagenet.pth")}, "model"))
    assert model.backbone_load_report.dropped == ["head.bias", "head.weight"]
    assert all(torch.equal(model.backbone.state_dict()[k], v) for k, v in state.items() if not k.startswith("head."))
    del state["block3.1.mlp.fc1_conv.bias"]
    torch.save({"model": state}, tmp_path / "partial.pth")
    partial = derive(cfg, {"pretrained": str(tmp_path / "partial.pth")}, "model")
    with pytest.raises(WeightsError, match=r"partial\.pth: .*1 missing: block3\.1\.mlp\.fc1_conv\.bias"):
        build_model(partial)
    assert build_model(partial, strict=False).backbone_load_report.missing == ["block3.1.mlp.fc1_conv.bias"]


def test_a_backbone_is_created_from_its_imagenet_checkpoint(tmp_path):
    state = create_model("espikeformer_5m").state_dict()
    torch.save({"model": {f"module.{k}": v for k, v in state.items()}}, tmp_path / "e5m.pth")
    backbone = create_model("espikeformer_5m", pretrained=tmp_path / "e5m.pth")
    assert backbone.load_report.complete
    with pytest.raises(WeightsError, match=r"tensors differ in shape, e\.g\. downsample1_1\.encode_conv\.weight: "
                       r"\(16, 3, 7, 7\) in the file, \(24, 3, 7, 7\) here"):
        create_model("espikeformer_10m", pretrained=tmp_path / "e5m.pth")


def test_a_file_holding_code_is_refused(tmp_path):
    torch.save({"model": {}, "hook": print}, tmp_path / "evil.pt")
    with pytest.raises(WeightsError, match=r"evil\.pt: refused: the file holds pickled code") as err:
        create_model("sbmvtrack_tiny", pretrained=tmp_path / "evil.pt")
    assert "weights_only=False" not in str(err.value)


def _bad_files(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Bad weights files -> (file, what the message says)."""
    torch.save({"model": {}, "hook": print}, tmp_path / "evil.pt")
    (tmp_path / "damaged.pt").write_bytes(b"PK\x03\x04 a truncated zip")
    torch.save({"weights": {}}, tmp_path / "foreign.pt")
    return {"missing": (tmp_path / "gone.pt", "checkpoint not found: .*gone\\.pt"),
            "code": (tmp_path / "evil.pt", "evil\\.pt: refused: the file holds pickled code .*it asks for print"),
            "damaged": (tmp_path / "damaged.pt", "damaged\\.pt: cannot read checkpoint"),
            "foreign": (tmp_path / "foreign.pt", "foreign\\.pt: not an sbmvtrack checkpoint \\(no 'model' entry\\)")}


@pytest.mark.parametrize("kind", ["missing", "code", "damaged", "foreign"])
def test_the_tracker_and_the_inference_loaders_read_files_alike(tmp_path, kind):
    # One reader (models/checkpoint_file.py): the same refusal, each in its caller's error type.
    path, says = _bad_files(tmp_path)[kind]
    with pytest.raises(WeightsError, match=says) as by_registry:
        create_model("sbmvtrack_tiny", pretrained=path)
    with pytest.raises(CheckpointError, match=says) as by_checkpoint:
        load_checkpoint(path)
    assert str(by_registry.value) == str(by_checkpoint.value)
    assert "weights_only=False" not in str(by_registry.value)
