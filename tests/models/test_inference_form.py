"""Blocks declare their inference form (models/layers.py: InferenceForm); fuse.py applies the declarations.

The fused network's outputs are tests/models/test_fuse.py's; these check that a declaration the blocks do not
keep up with fails loudly, and that no module has its class swapped.
"""

import ast
from pathlib import Path

import pytest
import torch

import sbmvtrack
from sbmvtrack.models import create_model
from sbmvtrack.models.fuse import CastingSynConv1d, CastingSynConv2d, fuse_for_inference
from sbmvtrack.models.layers import InferenceForm


def _class_assignments(tree: ast.AST) -> list[int]:
    lines = []
    for node in ast.walk(tree):
        targets = node.targets if isinstance(node, ast.Assign) else [getattr(node, "target", None)]
        if any(isinstance(t, ast.Attribute) and t.attr == "__class__" for t in targets):
            lines.append(node.lineno)
        if (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "setattr" and len(node.args) > 1
                and isinstance(node.args[1], ast.Constant) and node.args[1].value == "__class__"):
            lines.append(node.lineno)
    return lines


def test_no_module_of_the_package_assigns_a_class():
    root = Path(sbmvtrack.__file__).parent
    found = {str(p.relative_to(root)): lines for p in sorted(root.rglob("*.py"))
             if (lines := _class_assignments(ast.parse(p.read_text(encoding="utf-8"))))}
    assert found == {}
    assert _class_assignments(ast.parse("m.__class__ = A\nsetattr(m, '__class__', A)\n")) == [1, 2]


@pytest.fixture
def tiny():
    torch.manual_seed(0)
    return create_model("sbmvtrack_tiny").eval()


def test_the_declarations_decide_the_fused_layers(tiny):
    fused = fuse_for_inference(tiny, channels_last=True, precision="bf16")
    mlp = fused.backbone.block3[0].mlp
    assert type(mlp.fc1_conv) is CastingSynConv1d and mlp.fc1_conv.output_dtype is None  # feeds a neuron
    assert mlp.fc2_conv.output_dtype == torch.float32  # declared: joins the residual stream
    assert type(fused.backbone.downsample1_1.encode_conv) is CastingSynConv2d
    assert fused.backbone.downsample1_1.encode_conv.input_format is torch.channels_last  # the stem
    assert fused.head.score.out.weight.dtype == torch.float32  # declared fp32_weights
    assert fused.head.score.convs[1][0].weight.dtype == torch.bfloat16
    # the originals are untouched: fusing replaced modules in a copy, it did not change them
    assert type(tiny.backbone.block3[0].mlp.fc1_conv).__name__ == "SynConv1d"


def test_an_undeclared_batchnorm_is_refused_by_name(tiny):
    block = tiny.backbone.ConvBlock1_1[0]
    block.inference_form = InferenceForm(batchnorm_folds=(("conv1", "bn1"),), fp32_outputs=("conv2",))
    with pytest.raises(ValueError, match=r"BatchNorm 'backbone\.ConvBlock1_1\.0\.bn2' is in no module's inference_f"):
        fuse_for_inference(tiny)


def test_a_declaration_of_a_layer_the_block_lacks_is_refused(tiny):
    block = tiny.backbone.ConvBlock1_1[0]
    block.inference_form = InferenceForm(batchnorm_folds=(("conv1", "bn1"), ("conv3", "bn2")))
    with pytest.raises(ValueError, match=r"ConvBlock 'backbone\.ConvBlock1_1\.0' declares 'conv3' .* nothing"):
        fuse_for_inference(tiny)
    block.inference_form = InferenceForm(batchnorm_folds=(("bn1", "conv1"), ("conv2", "bn2")))
    with pytest.raises(ValueError, match="declares 'bn1' .* BatchNorm2d, not a SynConv1d or SynConv2d"):
        fuse_for_inference(tiny)


def test_an_undeclared_attention_product_is_refused(tiny):
    attn = tiny.backbone.block4[0].attn
    attn.inference_form = InferenceForm(fp32_outputs=("proj_conv.0",),
                                        product_scales=(("kv_product", ("k_spike", "v_spike")),))
    with pytest.raises(ValueError, match=r"product 'backbone\.block4\.0\.attn\.q_product' is in no module's"):
        fuse_for_inference(tiny)

