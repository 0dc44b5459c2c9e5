"""Synaptic layers that run on integer activations or on binary spike trains.

In spike mode a layer receives a :class:`SpikeTrain` and accumulates its weights over each binary
slot (an AC per spike), then divides by D and adds the bias once; this equals the layer applied to
the integer activation. Each layer class also knows its dense MAC count for the accounting.

Every module that owns synaptic layers declares, in ``feeds``, which neuron feeds each of them;
:func:`feeder_map` resolves those declarations for the whole network (the layer table, the fused
network's scale folding and its bf16 casting all read it). A module whose layers the inference transform
changes also declares how, in its ``inference_form`` (:class:`InferenceForm`, read by models/fuse.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch.nn.functional as F
from torch import Tensor, nn

from .neuron import SpikeTrain


def _over_train(fn, x: SpikeTrain) -> Tensor:
    d = x.spikes.shape[0]
    flat = x.spikes.reshape(d * x.spikes.shape[1], *x.spikes.shape[2:])
    out = fn(flat)
    return out.reshape(d, -1, *out.shape[1:]).sum(0) / x.levels


class SynConv2d(nn.Conv2d):
    """nn.Conv2d that also accepts a spike train (same parameter names as nn.Conv2d)."""

    def forward(self, x: Tensor | SpikeTrain) -> Tensor:  # type: ignore[override]
        if not isinstance(x, SpikeTrain):
            return super().forward(x)
        out = _over_train(lambda s: self._conv_forward(s, self.weight, None), x)
        return out if self.bias is None else out + self.bias.view(1, -1, 1, 1)

    def dense_macs(self, output: Tensor) -> int:
        kh, kw = self.kernel_size
        per_out = kh * kw * self.in_channels // self.groups
        return per_out * output.shape[1] * output.shape[2] * output.shape[3]


class SynConv1d(nn.Conv1d):
    """nn.Conv1d (used as a token-wise linear layer) that also accepts a spike train."""

    def forward(self, x: Tensor | SpikeTrain) -> Tensor:  # type: ignore[override]
        if not isinstance(x, SpikeTrain):
            return super().forward(x)
        out = _over_train(lambda s: F.conv1d(s, self.weight, None, self.stride, self.padding, self.dilation,
                                             self.groups), x)
        return out if self.bias is None else out + self.bias.view(1, -1, 1)

    def dense_macs(self, output: Tensor) -> int:
        return self.kernel_size[0] * self.in_channels // self.groups * output.shape[1] * output.shape[2]


def _heads(x: Tensor, heads: int) -> Tensor:
    """(..., C, N) -> (..., heads, N, C/heads)."""
    *lead, c, n = x.shape
    return x.reshape(*lead, heads, c // heads, n).transpose(-1, -2)


class KeyValueProduct(nn.Module):
    """kᵀv per head: the first attention product of SDSA (linear in the token count)."""

    def __init__(self, heads: int) -> None:
        super().__init__()
        self.heads = heads

    def forward(self, k: Tensor | SpikeTrain, v: Tensor | SpikeTrain) -> Tensor:
        if isinstance(k, SpikeTrain) and isinstance(v, SpikeTrain):
            # Accumulate over every pair of binary slots: both operands are spikes.
            kh = _heads(k.spikes.flatten(-2), self.heads).unsqueeze(1)  # (D,1,B,h,N,c)
            vh = _heads(v.spikes.flatten(-2), self.heads).unsqueeze(0)  # (1,D,B,h,N,c')
            return (kh.transpose(-1, -2) @ vh).sum((0, 1)) / (k.levels * v.levels)
        kh = _heads(_dense(k).flatten(-2), self.heads)
        vh = _heads(_dense(v).flatten(-2), self.heads)
        return kh.transpose(-1, -2) @ vh  # (B, h, c, c')

    @staticmethod
    def dense_macs(output: Tensor, tokens: int) -> int:
        return output.shape[1] * output.shape[2] * output.shape[3] * tokens


class QueryProduct(nn.Module):
    """q(kᵀv) per head, scaled: the second attention product of SDSA."""

    def __init__(self, heads: int, scale: float) -> None:
        super().__init__()
        self.heads = heads
        self.scale = scale

    def forward(self, q: Tensor | SpikeTrain, kv: Tensor) -> Tensor:
        if isinstance(q, SpikeTrain):
            qh = _heads(q.spikes.flatten(-2), self.heads)  # (D,B,h,N,c)
            out = (qh @ kv).sum(0) / q.levels
        else:
            out = _heads(_dense(q).flatten(-2), self.heads) @ kv  # (B,h,N,c')
        b, h, n, c = out.shape
        return (out * self.scale).transpose(-1, -2).reshape(b, h * c, n)

    @staticmethod
    def dense_macs(output: Tensor, inner: int) -> int:
        return output.shape[1] * output.shape[2] * inner


def _dense(x: Tensor | SpikeTrain) -> Tensor:
    return x.to_dense() if isinstance(x, SpikeTrain) else x


SYNAPTIC_TYPES = (SynConv2d, SynConv1d, KeyValueProduct, QueryProduct)


@dataclass(frozen=True)
class InferenceForm:
    """How the inference transform (models/fuse.py) treats a module's own layers.

    Paths are relative to the declaring module, as in ``feeds``. The declaration sits next to the layers
    it names, so a block that changes its layers changes it too; fuse.py refuses a BatchNorm that no
    block declares rather than guessing which conv it follows.
    """

    # (conv, bn): the BN normalizes that conv's output and folds into its weights
    batchnorm_folds: tuple[tuple[str, str], ...] = ()
    # bf16 mode: convs whose output joins the fp32 residual stream (or starts it) hand it on in fp32
    fp32_outputs: tuple[str, ...] = ()
    # bf16 mode: convs that keep fp32 weights (outputs the tracker decodes)
    fp32_weights: tuple[str, ...] = ()
    # (attention product, the neurons whose 1/D it absorbs): a product's operands are not conv weights
    product_scales: tuple[tuple[str, tuple[str, ...]], ...] = ()


class ConvBN(nn.Sequential):
    """Conv followed by BatchNorm, as `<name>.0` / `<name>.1` (the reference's key layout)."""

    inference_form = InferenceForm(batchnorm_folds=(("0", "1"),))


def conv_bn(cin: int, cout: int, kernel: int = 1, stride: int = 1, groups: int = 1, bias: bool = False
            ) -> ConvBN:
    return ConvBN(SynConv2d(cin, cout, kernel, stride, kernel // 2, groups=groups, bias=bias), nn.BatchNorm2d(cout))


def resolve_path(owner: str, path: str) -> str:
    """A `feeds` path is relative to its owning module; a leading '^' makes it relative to the parent."""
    base = owner
    while path.startswith("^"):
        base, path = base.rpartition(".")[0], path[1:]
    return f"{base}.{path}" if base else path


def feeder_map(model: nn.Module) -> dict[str, str | None]:
    """Synaptic layer name -> the name of the neuron that feeds it, from each module's ``feeds`` list."""
    mapping: dict[str, str | None] = {}
    for name, module in model.named_modules():
        for neuron, layer in getattr(module, "feeds", []):
            mapping[resolve_path(name, layer)] = None if neuron is None else resolve_path(name, neuron)
    return mapping
