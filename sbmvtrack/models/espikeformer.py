"""E-SpikeFormer backbone (Yao et al., TPAMI 2025), as in the reference release, with NI-LIF neurons.

Stages (overall stride 16; widths e = embed_dims, the stem outputs e0/2):
  1. downsample1_1 (7x7 s2 stem, fed real pixels) + ConvBlock1_1
  2. downsample1_2 (3x3 s2) + ConvBlock1_2
  3. downsample2 (3x3 s2) + ConvBlock2_1, ConvBlock2_2
  4. downsample3 (3x3 s2) + block3.{0..5} (transformer blocks)
  5. downsample4 (3x3 s1) + block4.{0,1}
Module names follow the official checkpoints so that their state dicts load directly. Residuals are
taken on the pre-spike tensor; BN only, no LayerNorm. Every synaptic layer records which neuron feeds
it in ``feeds`` (relative module paths) for the compute accounting.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

from torch import Tensor, nn

from .checkpoint_file import read_weights_file
from .layers import InferenceForm, KeyValueProduct, QueryProduct, SynConv1d, SynConv2d, conv_bn
from .neuron import NILIF
from .weights import LoadReport, WeightsError, load_weights

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class NeuronSpec:
    levels: int = 4
    timesteps: int = 1
    leak: float = 0.5

    def make(self) -> NILIF:
        return NILIF(self.levels, self.timesteps, self.leak)


DEFAULT_NEURON = NeuronSpec()  # D = 4, T = 1 (the paper's setting); frozen, so safe to share


class Downsample(nn.Module):
    """[spike] -> conv (with bias) -> BN. The stem (first layer) has no neuron: it sees real pixels."""

    inference_form = InferenceForm(batchnorm_folds=(("encode_conv", "encode_bn"),), fp32_outputs=("encode_conv",))

    def __init__(self, cin: int, cout: int, kernel: int, stride: int, neuron: NeuronSpec, first: bool) -> None:
        super().__init__()
        self.encode_conv = SynConv2d(cin, cout, kernel, stride, kernel // 2, bias=True)
        self.encode_bn = nn.BatchNorm2d(cout)
        self.first_layer = first
        if not first:
            self.encode_spike = neuron.make()
        self.feeds = [(None if first else "encode_spike", "encode_conv")]

    def forward(self, x: Tensor) -> Tensor:
        if not self.first_layer:
            x = self.encode_spike(x)
        return self.encode_bn(self.encode_conv(x))


class SepConv(nn.Module):
    """SSConv: SN, pw 1x1 d->2d, BN, SN, depthwise kxk, BN, SN, pw 2d->d, BN."""

    inference_form = InferenceForm(fp32_outputs=("pwconv2.0",))  # each conv_bn declares its own fold

    def __init__(self, dim: int, kernel: int, neuron: NeuronSpec, expansion: int = 2) -> None:
        super().__init__()
        med = dim * expansion
        self.spike1 = neuron.make()
        self.pwconv1 = conv_bn(dim, med)
        self.spike2 = neuron.make()
        self.dwconv = conv_bn(med, med, kernel, groups=med)
        self.spike3 = neuron.make()
        self.pwconv2 = conv_bn(med, dim)
        self.feeds = [("spike1", "pwconv1.0"), ("spike2", "dwconv.0"), ("spike3", "pwconv2.0")]

    def forward(self, x: Tensor) -> Tensor:
        x = self.pwconv1(self.spike1(x))
        x = self.dwconv(self.spike2(x))
        return self.pwconv2(self.spike3(x))


class ConvBlock(nn.Module):
    """U' = U + SSConv(U); U'' = U' + ChConv(U'), ChConv = SN, 3x3 d->4d, BN, SN, 3x3 4d->d, BN."""

    inference_form = InferenceForm(batchnorm_folds=(("conv1", "bn1"), ("conv2", "bn2")), fp32_outputs=("conv2",))

    def __init__(self, dim: int, mlp_ratio: int, neuron: NeuronSpec) -> None:
        super().__init__()
        self.Conv = SepConv(dim, 7, neuron)
        self.spike1 = neuron.make()
        self.conv1 = SynConv2d(dim, dim * mlp_ratio, 3, 1, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(dim * mlp_ratio)
        self.spike2 = neuron.make()
        self.conv2 = SynConv2d(dim * mlp_ratio, dim, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(dim)
        self.feeds = [("spike1", "conv1"), ("spike2", "conv2")]

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.Conv(x)
        return x + self.bn2(self.conv2(self.spike2(self.bn1(self.conv1(self.spike1(x))))))


class SDSA(nn.Module):
    """Spike-driven self-attention without softmax: q (kᵀv) * 2 * (d/heads)^-0.5, v 4x wide."""

    inference_form = InferenceForm(
        fp32_outputs=("proj_conv.0",),
        product_scales=(("kv_product", ("k_spike", "v_spike")), ("q_product", ("q_spike",))),
    )

    def __init__(self, dim: int, heads: int, neuron: NeuronSpec, v_ratio: int = 4) -> None:
        super().__init__()
        if dim % heads:
            raise ValueError(f"SDSA: dim {dim} is not divisible by {heads} heads")
        self.dim, self.heads = dim, heads
        self.head_spike = neuron.make()
        self.q_conv = conv_bn(dim, dim)
        self.k_conv = conv_bn(dim, dim)
        self.v_conv = conv_bn(dim, dim * v_ratio)
        self.q_spike = neuron.make()
        self.k_spike = neuron.make()
        self.v_spike = neuron.make()
        self.kv_product = KeyValueProduct(heads)
        self.q_product = QueryProduct(heads, 2 * (dim // heads) ** -0.5)
        self.attn_spike = neuron.make()
        self.proj_conv = conv_bn(dim * v_ratio, dim)
        self.feeds = [
            ("head_spike", "q_conv.0"), ("head_spike", "k_conv.0"), ("head_spike", "v_conv.0"),
            ("k_spike", "kv_product"), ("q_spike", "q_product"), ("attn_spike", "proj_conv.0"),
        ]

    def forward(self, x: Tensor) -> Tensor:
        b, _, h, w = x.shape
        s = self.head_spike(x)
        q = self.q_spike(self.q_conv(s))
        k = self.k_spike(self.k_conv(s))
        v = self.v_spike(self.v_conv(s))
        y = self.q_product(q, self.kv_product(k, v))  # (B, 4d, N)
        y = self.attn_spike(y.reshape(b, -1, h, w))
        return self.proj_conv(y)


class ChannelMLP(nn.Module):
    """ChMLP: SN, 1x1 Conv1d (bias) d->4d, BN1d, SN, 1x1 Conv1d (bias) 4d->d, BN1d."""

    inference_form = InferenceForm(batchnorm_folds=(("fc1_conv", "fc1_bn"), ("fc2_conv", "fc2_bn")),
                                   fp32_outputs=("fc2_conv",))

    def __init__(self, dim: int, ratio: int, neuron: NeuronSpec) -> None:
        super().__init__()
        hidden = dim * ratio
        self.fc1_spike = neuron.make()
        self.fc1_conv = SynConv1d(dim, hidden, 1)
        self.fc1_bn = nn.BatchNorm1d(hidden)
        self.fc2_spike = neuron.make()
        self.fc2_conv = SynConv1d(hidden, dim, 1)
        self.fc2_bn = nn.BatchNorm1d(dim)
        self.feeds = [("fc1_spike", "fc1_conv"), ("fc2_spike", "fc2_conv")]

    def forward(self, x: Tensor) -> Tensor:
        b, c, h, w = x.shape
        y = self.fc1_bn(self.fc1_conv(self.fc1_spike(x.flatten(2))))
        y = self.fc2_bn(self.fc2_conv(self.fc2_spike(y)))
        return y.reshape(b, c, h, w)


class TransformerBlock(nn.Module):
    """U' = U + SSConv(U) (3x3 depthwise); U'' = U' + SDSA(U'); U''' = U'' + ChMLP(U'')."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int, neuron: NeuronSpec) -> None:
        super().__init__()
        self.conv = SepConv(dim, 3, neuron)
        self.attn = SDSA(dim, heads, neuron)
        self.mlp = ChannelMLP(dim, mlp_ratio, neuron)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.conv(x)
        x = x + self.attn(x)
        return x + self.mlp(x)


STAGE_OF_PREFIX = {
    "downsample1_1": "stage1", "ConvBlock1_1": "stage1",
    "downsample1_2": "stage2", "ConvBlock1_2": "stage2",
    "downsample2": "stage3", "ConvBlock2_1": "stage3", "ConvBlock2_2": "stage3",
    "downsample3": "stage4", "block3": "stage4",
    "downsample4": "stage5", "block4": "stage5",
}


class ESpikeFormer(nn.Module):
    """The E-SpikeFormer feature extractor (no classifier)."""

    def __init__(
        self,
        embed_dims: list[int] | tuple[int, ...] = (48, 96, 192, 240),
        heads: int = 8,
        mlp_ratio: int = 4,
        depths: list[int] | tuple[int, ...] = (6, 2),
        neuron: NeuronSpec = DEFAULT_NEURON,
        in_channels: int = 3,
    ) -> None:
        super().__init__()
        e0, e1, e2, e3 = embed_dims
        self.embed_dims = list(embed_dims)
        self.downsample1_1 = Downsample(in_channels, e0 // 2, 7, 2, neuron, first=True)
        self.ConvBlock1_1 = nn.ModuleList([ConvBlock(e0 // 2, mlp_ratio, neuron)])
        self.downsample1_2 = Downsample(e0 // 2, e0, 3, 2, neuron, first=False)
        self.ConvBlock1_2 = nn.ModuleList([ConvBlock(e0, mlp_ratio, neuron)])
        self.downsample2 = Downsample(e0, e1, 3, 2, neuron, first=False)
        self.ConvBlock2_1 = nn.ModuleList([ConvBlock(e1, mlp_ratio, neuron)])
        self.ConvBlock2_2 = nn.ModuleList([ConvBlock(e1, mlp_ratio, neuron)])
        self.downsample3 = Downsample(e1, e2, 3, 2, neuron, first=False)
        self.block3 = nn.ModuleList([TransformerBlock(e2, heads, mlp_ratio, neuron) for _ in range(depths[0])])
        self.downsample4 = Downsample(e2, e3, 3, 1, neuron, first=False)
        self.block4 = nn.ModuleList([TransformerBlock(e3, heads, mlp_ratio, neuron) for _ in range(depths[1])])

    @property
    def token_dim(self) -> int:
        """Width of the tokens the RPM embeddings are added to (the input of the transformer stages)."""
        return self.embed_dims[2]

    @property
    def out_dim(self) -> int:
        return self.embed_dims[3]

    def forward_conv_stages(self, x: Tensor) -> Tensor:
        """Stages 1-3 and the stride-16 downsample of stage 4: pixels -> (B, e2, H/16, W/16) tokens."""
        return self.forward_conv_stages_keeping_stride8(x)[1]

    def forward_conv_stages_keeping_stride8(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """As :meth:`forward_conv_stages`, also returning stage 3's stride-8 output (B, e1, H/8, W/8)."""
        fine = self._conv_stage_outputs(x)[-1]
        return fine, self.downsample3(fine)

    def forward_transformer_stages(self, x: Tensor) -> Tensor:
        for blk in self.block3:
            x = blk(x)
        x = self.downsample4(x)
        for blk in self.block4:
            x = blk(x)
        return x

    def _conv_stage_outputs(self, x: Tensor) -> list[Tensor]:
        outs = []
        x = self.ConvBlock1_1[0](self.downsample1_1(x))
        outs.append(x)
        x = self.ConvBlock1_2[0](self.downsample1_2(x))
        outs.append(x)
        x = self.downsample2(x)
        x = self.ConvBlock2_2[0](self.ConvBlock2_1[0](x))
        outs.append(x)
        return outs

    def forward_stage_outputs(self, x: Tensor) -> list[Tensor]:
        """Plain image in, the five stage outputs out (strides 2, 4, 8, 16, 16): for layer-wise comparison.

        (Not the tracker's ``SBMVTrack.forward_features``, which returns the per-view token features.)
        """
        outs = self._conv_stage_outputs(x)
        x = self.downsample3(outs[-1])
        for blk in self.block3:
            x = blk(x)
        outs.append(x)
        x = self.downsample4(x)
        for blk in self.block4:
            x = blk(x)
        outs.append(x)
        return outs

    def forward(self, x: Tensor) -> Tensor:
        return self.forward_transformer_stages(self.forward_conv_stages(x))


def load_official_checkpoint(backbone: ESpikeFormer, path: str | Path, strict: bool = True) -> LoadReport:
    """Load an official E-SpikeFormer ImageNet checkpoint (.pth, state dict under 'model'), by its own key names.

    The classifier ``head.*`` (which the backbone does not have) is dropped and reported as such. Any
    other missing or unexpected key, or a shape that differs, raises ``models.weights.WeightsError``
    naming the keys; ``strict=False`` loads what matches and returns the rest in the report instead. A
    missing, damaged or code-holding file raises it too, naming the file (models/checkpoint_file.py).
    """
    blob = read_weights_file(path, WeightsError)
    state = blob.get("model", blob) if isinstance(blob, dict) else None
    if not isinstance(state, dict):
        raise ValueError(f"{path}: expected a state dict (optionally under 'model'), got {type(blob).__name__}")
    state = {k.removeprefix("module."): v for k, v in state.items()}
    dropped = [k for k in state if k.startswith("head.")]
    state = {k: v for k, v in state.items() if not k.startswith("head.")}
    report = load_weights(backbone, state, strict, str(path), dropped)
    log.info("loaded %s: %d missing, %d unexpected, %d classifier keys dropped", path, len(report.missing),
             len(report.unexpected), len(dropped))
    return report


def espikeformer_10m(neuron: NeuronSpec = DEFAULT_NEURON) -> ESpikeFormer:
    """E-SpikeFormer-10M (the 'm' config: 9.78M parameters without the classifier)."""
    return ESpikeFormer((48, 96, 192, 240), neuron=neuron)


def espikeformer_5m(neuron: NeuronSpec = DEFAULT_NEURON) -> ESpikeFormer:
    """E-SpikeFormer-5.1M (the 's' config: 4.91M parameters without the classifier)."""
    return ESpikeFormer((32, 64, 128, 192), neuron=neuron)
