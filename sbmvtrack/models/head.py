"""Spiking centre head (OSTrack-style): score, offset and size branches on the search tokens.

Each branch: 4 x [Conv3x3 + BN + NI-LIF] at c, c/2, c/4, c/8 channels (c = 256 in the paper), then a
1x1 output conv with no BN and no neuron. A neuron at the head input turns the backbone's real-valued
output into spikes, so every head conv is spike-driven. Score and size pass through a sigmoid
clamped to [1e-4, 1 - 1e-4]; the box is decoded at the argmax of the score map.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .espikeformer import DEFAULT_NEURON, NeuronSpec
from .layers import InferenceForm, SynConv2d, conv_bn


class SpikingBranch(nn.Module):
    inference_form = InferenceForm(fp32_weights=("out",))  # bf16 mode: the decoded maps stay fp32

    def __init__(self, cin: int, channels: int, cout: int, neuron: NeuronSpec, input_feeder: str) -> None:
        super().__init__()
        widths = [cin, channels, channels // 2, channels // 4, channels // 8]
        self.convs = nn.ModuleList([conv_bn(widths[i], widths[i + 1], 3, bias=True) for i in range(4)])
        self.spikes = nn.ModuleList([neuron.make() for _ in range(4)])
        self.out = SynConv2d(widths[-1], cout, 1)
        # The first conv is fed by the head's shared input neuron (a sibling module).
        self.feeds = [(input_feeder, "convs.0.0")] + [(f"spikes.{i}", f"convs.{i + 1}.0") for i in range(3)]
        self.feeds.append(("spikes.3", "out"))

    def forward(self, s: Tensor) -> Tensor:
        x = s
        for conv, spike in zip(self.convs, self.spikes, strict=True):
            x = spike(conv(x))
        return self.out(x)


class FineSearchInput(nn.Module):
    """The head's input for a stride-8 score map (``model.head_stride: 8``; not in the paper).

    The stride-16 search tokens, upsampled x2 (nearest, no synapses), plus a 1x1 spiking projection of
    the backbone's stride-8 features of the search region (stage 3's output, before the stride-16
    downsample): the map gets twice the cells per side at the same input size, and the finer cells
    see finer features, while the transformer stages keep their stride-16 cost.
    """

    inference_form = InferenceForm(fp32_outputs=("project.0",))  # joins the fp32 token stream

    def __init__(self, fine_dim: int, out_dim: int, neuron: NeuronSpec) -> None:
        super().__init__()
        self.fine_spike = neuron.make()
        self.project = conv_bn(fine_dim, out_dim, 1)
        self.feeds = [("fine_spike", "project.0")]

    def forward(self, tokens: Tensor, fine: Tensor) -> Tensor:
        return F.interpolate(tokens, scale_factor=2, mode="nearest") + self.project(self.fine_spike(fine))


SCORE_PRIOR_BIAS = -2.19  # logit of 0.1
SIZE_PRIOR_BIAS = -1.0986  # logit of 0.25


def clamped_sigmoid(x: Tensor) -> Tensor:
    return torch.clamp(torch.sigmoid(x), 1e-4, 1 - 1e-4)


class SpikingCenterHead(nn.Module):
    def __init__(self, cin: int, channels: int = 256, neuron: NeuronSpec = DEFAULT_NEURON) -> None:
        super().__init__()
        if channels % 8:
            raise ValueError(f"head_channels must be a multiple of 8, got {channels}")
        self.input_spike = neuron.make()
        self.score = SpikingBranch(cin, channels, 1, neuron, "^input_spike")
        self.offset = SpikingBranch(cin, channels, 2, neuron, "^input_spike")
        self.size = SpikingBranch(cin, channels, 2, neuron, "^input_spike")
        # Focal-loss prior (CenterNet): start every cell at p ~= 0.1 rather than 0.5, so the early steps
        # learn where the target is instead of spending hundreds of steps pushing the background down.
        nn.init.constant_(self.score.out.bias, SCORE_PRIOR_BIAS)
        # Sizes start at the size a target has in a search crop of factor 4 (w, h ~ 1/4 of the crop), so
        # an untrained size branch does not make the tracker's next search region explode or collapse.
        nn.init.constant_(self.size.out.bias, SIZE_PRIOR_BIAS)

    def forward(self, x: Tensor) -> dict[str, Tensor]:
        s = self.input_spike(x)
        score = clamped_sigmoid(self.score(s))
        size = clamped_sigmoid(self.size(s))
        offset = self.offset(s)
        return {"score_map": score, "size_map": size, "offset_map": offset,
                "pred_boxes": decode_boxes(score, size, offset)}


def score_logit_ceiling(head: SpikingCenterHead) -> float:
    """The largest score logit ``head`` can emit: its output conv reads spikes in [0, 1], so the bias plus
    the sum of the positive weights. Peaks at this ceiling tie, and no score exceeds its sigmoid."""
    out = head.score.out
    return float(out.bias.detach().sum() + out.weight.detach().clamp_min(0).sum())


def decode_boxes(score: Tensor, size: Tensor, offset: Tensor) -> Tensor:
    """Normalized (cx, cy, w, h) at the argmax of ``score`` (B, 1, H, W)."""
    w = score.shape[-1]
    idx = score.flatten(1).argmax(1)
    return decode_at(size, offset, idx % w, idx // w)


def decode_at(size: Tensor, offset: Tensor, ix: Tensor, iy: Tensor) -> Tensor:
    """Normalized (cx, cy, w, h) read from the size and offset maps (B, 2, H, W) at cells (ix, iy)."""
    b, _, h, w = size.shape
    gather = (iy * w + ix).view(b, 1, 1).expand(b, 2, 1)
    wh = size.flatten(2).gather(2, gather).squeeze(2)
    off = offset.flatten(2).gather(2, gather).squeeze(2)
    cx = (ix.to(off.dtype) + off[:, 0]) / w
    cy = (iy.to(off.dtype) + off[:, 1]) / h
    return torch.stack([cx, cy, wh[:, 0], wh[:, 1]], dim=1)
