"""Inference-time transform of an SBMVTrack network: same outputs, fewer and cheaper ops.

Applied to a network loaded for tracking (``sbmvtrack track / test / profile / export``), never in
training: the result has no BatchNorm left to train and its neurons have no surrogate gradient.

Each block declares what the transform does to its layers (``inference_form``, see models/layers.py);
this module applies the declarations by path and replaces modules (never their classes), so every
module path is unchanged.

1. **BatchNorm folding.** Every BN (eval mode, running statistics) is folded into the conv or token-wise
   linear its block declares it follows:
   ``W' = W * g / sqrt(var + eps)``, ``b' = (b - mean) * g / sqrt(var + eps) + beta``
   (computed in float64, stored in the parameter dtype); the BN becomes ``nn.Identity`` so that every
   module path (the layer table, the spike recorder, the ``feeds`` declarations) is unchanged.
2. **Fused NI-LIF.** Each neuron emits the integer activation ``k = clip(round(u), 0, D)`` as two ops
   (``round`` then an in-place ``clamp_``; torch.round rounds half to even, as in training) instead of
   the training path's autograd function, clamp and division. The ``1/D`` scale of ``S = k / D`` is
   folded into the weights of every synaptic layer the neuron feeds (exact for D a power of two).
3. **Attention layout.** The two SDSA products run on the (B, C, N) token layout the convs produce:
   ``kv = k vᵀ`` per head and ``y = kvᵀ q``, whose result is already laid out as (B, 4d, N), so the
   training path's transposes and the copy before the reshape are gone; the SDSA scale and the 1/D
   factors are applied to the small (c x c') ``kv`` matrix rather than to the (4d x N) output.
4. **Token-wise linears** (the 1x1 Conv1d of the channel MLP) run as one GEMM with the bias (``addmm``).
5. **channels_last** (optional, off by default for fp32, on for bf16: see the README benchmark section).

Exactness: folding changes float rounding at the ulp level, so a pre-activation that lies within a
few ulps of a rounding boundary (x.5) can round the other way; the tests bound how many do and check
that they all lie that close to a boundary (see tests/models/test_fuse.py). Folding BN into a preceding layer
is the standard inference transform (e.g. Jacob et al., CVPR 2018, "batch normalization folding").
"""

from __future__ import annotations

import copy
import math

import torch
from torch import Tensor, nn

from .layers import InferenceForm, KeyValueProduct, QueryProduct, SynConv1d, SynConv2d, feeder_map, resolve_path
from .neuron import NILIF, SpikeTrain, fp32

PRECISIONS = ("fp32", "bf16")  # the same names as sbmvtrack.tracking.backend_options

_CONVS = (SynConv1d, SynConv2d, nn.Conv1d, nn.Conv2d)
_BNS = (nn.BatchNorm1d, nn.BatchNorm2d)


class FusedNILIF(NILIF):
    """NI-LIF for inference: emits the integer activation k (0..D); the next layer carries the 1/D."""

    emits_integers = True

    def __init__(self, levels: int = 4, timesteps: int = 1, leak: float = 0.5,
                 out_dtype: torch.dtype | None = None) -> None:
        super().__init__(levels, timesteps, leak)
        self.out_dtype = out_dtype  # bf16 mode: the integers 0..D are exact in bf16, the next conv reads it

    @classmethod
    def from_neuron(cls, neuron: NILIF, out_dtype: torch.dtype | None = None) -> FusedNILIF:
        fused = cls(neuron.levels, neuron.timesteps, neuron.leak, out_dtype)
        fused.recorder = neuron.recorder
        return fused

    def forward(self, x: Tensor) -> Tensor:  # type: ignore[override]
        if self.spike_mode:
            raise RuntimeError("FusedNILIF has no spike-train mode: the fused network runs integer activations")
        # The membrane (T > 1) integrates in fp32. A bf16 input at T = 1 (a bf16 conv's output) is rounded as it
        # is: the integer nearest to a bf16 value is the one nearest to its fp32 value (torch computes bf16
        # round in fp32 lanes), so no cast is needed.
        k = self.activate(x if self.timesteps == 1 else fp32(x))
        if self.recorder is not None:
            self.recorder(self, k.float() / self.levels)
        return k if self.out_dtype is None else k.to(self.out_dtype)

    def fire(self, u: Tensor) -> Tensor:
        """k = clip(round(u), 0, D) as two ops, without the training path's autograd function."""
        return torch.round(u).clamp_(0, self.levels)


class FusedKeyValueProduct(KeyValueProduct):
    """kvᵀ per head on (B, C, H, W) integer spikes -> (B, heads, c, c'), times ``factor``."""

    def __init__(self, heads: int, factor: float) -> None:
        super().__init__(heads)
        self.factor = factor

    @classmethod
    def from_product(cls, product: KeyValueProduct, levels: int) -> FusedKeyValueProduct:
        """``levels``: the product of the D of both operands' neurons."""
        return cls(product.heads, 1.0 / levels)

    def forward(self, k: Tensor, v: Tensor) -> Tensor:  # type: ignore[override]
        if isinstance(k, SpikeTrain) or isinstance(v, SpikeTrain):
            raise RuntimeError("FusedKeyValueProduct runs integer activations, not spike trains")
        b = k.shape[0]
        k, v = k.float(), v.float()  # no-ops in fp32; in bf16 mode the sums exceed bf16's exact integers
        kh = k.reshape(b, self.heads, k.shape[1] // self.heads, -1)  # (B, h, c, N): a view
        vh = v.reshape(b, self.heads, v.shape[1] // self.heads, -1)  # (B, h, c', N)
        return (kh @ vh.transpose(-1, -2)).mul_(self.factor)  # (B, h, c, c'), small


class FusedQueryProduct(QueryProduct):
    """(kv)ᵀ q per head -> (B, h*c', N), already in the layout the next conv reads."""

    @classmethod
    def from_product(cls, product: QueryProduct, levels: int) -> FusedQueryProduct:
        """``levels``: the D of the query's neuron."""
        return cls(product.heads, product.scale / levels)

    def forward(self, q: Tensor, kv: Tensor) -> Tensor:  # type: ignore[override]
        if isinstance(q, SpikeTrain):
            raise RuntimeError("FusedQueryProduct runs integer activations, not spike trains")
        b = q.shape[0]
        q = q.float()
        qh = q.reshape(b, self.heads, q.shape[1] // self.heads, -1)  # (B, h, c, N)
        kv = kv * self.scale  # tiny (B, h, c, c')
        out = kv.transpose(-1, -2) @ qh  # (B, h, c', N), contiguous
        return out.reshape(b, -1, out.shape[-1])


def _rebuilt(cls: type[nn.Module], conv: nn.Module) -> nn.Module:
    """A ``cls`` layer with ``conv``'s geometry that shares (not copies) its weight and bias."""
    new = cls(conv.in_channels, conv.out_channels, conv.kernel_size, stride=conv.stride, padding=conv.padding,
              dilation=conv.dilation, groups=conv.groups, bias=conv.bias is not None,
              padding_mode=conv.padding_mode, device="meta")  # meta: no weights allocated only to be dropped
    new.weight = conv.weight
    new.bias = conv.bias
    new.train(conv.training)
    return new


class CastingSynConv2d(SynConv2d):
    """SynConv2d that casts its input to its weight dtype (and memory format), its output to ``output_dtype``.

    bf16 mode: spikes are exact in bf16; an output that joins the fp32 residual stream is cast to fp32
    (fp32 + bf16 sums take a slow path), one that feeds a neuron stays bf16. channels_last: the stem
    converts the (NCHW) RPM canvas once, and every later conv then sees channels_last inputs.
    """

    input_format = torch.contiguous_format
    output_dtype: torch.dtype | None = torch.float32

    @classmethod
    def from_conv(cls, conv: SynConv2d) -> CastingSynConv2d:
        return conv if isinstance(conv, cls) else _rebuilt(cls, conv)

    def forward(self, x: Tensor) -> Tensor:  # type: ignore[override]
        if self.input_format is torch.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        out = super().forward(x.to(self.weight.dtype))
        return out if self.output_dtype is None else out.to(self.output_dtype)


class CastingSynConv1d(SynConv1d):
    """The token-wise linear (1x1 Conv1d) of the fused network: one GEMM with the bias, on (1, C, N).

    Measured here: as fast as conv1d in fp32 on 1 thread, ~1.4x faster on 2, and ~3x faster in bf16,
    where conv1d reorders its input. Casts like :class:`CastingSynConv2d`.
    """

    output_dtype: torch.dtype | None = torch.float32

    @classmethod
    def from_conv(cls, conv: SynConv1d) -> CastingSynConv1d:
        return conv if isinstance(conv, cls) else _rebuilt(cls, conv)

    def forward(self, x: Tensor) -> Tensor:  # type: ignore[override]
        x = x.to(self.weight.dtype)
        pointwise = self.kernel_size == (1,) and self.stride == (1,) and self.padding == (0,) and self.groups == 1
        if pointwise and not isinstance(x, SpikeTrain) and x.dim() == 3 and x.shape[0] == 1:
            w = self.weight.view(self.weight.shape[0], -1)
            out = (torch.mm(w, x[0]) if self.bias is None else torch.addmm(self.bias[:, None], w, x[0])).unsqueeze(0)
        else:
            out = super().forward(x)
        return out if self.output_dtype is None else out.to(self.output_dtype)


def _casting(conv: nn.Module) -> CastingSynConv1d | CastingSynConv2d:
    return CastingSynConv1d.from_conv(conv) if isinstance(conv, SynConv1d) else CastingSynConv2d.from_conv(conv)


@torch.no_grad()
def fold_batchnorm(conv: nn.Module, bn: nn.Module) -> None:
    """Fold an eval-mode BN into the conv/linear before it (in place); the caller replaces the BN."""
    if bn.running_mean is None or bn.running_var is None:
        raise ValueError("fold_batchnorm: the BatchNorm tracks no running statistics")
    dtype = conv.weight.dtype
    inv_std = torch.rsqrt(bn.running_var.double() + bn.eps)
    gamma = bn.weight.double() if bn.weight is not None else torch.ones_like(inv_std)
    beta = bn.bias.double() if bn.bias is not None else torch.zeros_like(inv_std)
    scale = gamma * inv_std
    bias = conv.bias.double() if conv.bias is not None else torch.zeros_like(scale)
    shape = (-1,) + (1,) * (conv.weight.dim() - 1)
    conv.weight.copy_((conv.weight.double() * scale.view(shape)).to(dtype))
    new_bias = ((bias - bn.running_mean.double()) * scale + beta).to(dtype)
    if conv.bias is None:
        conv.bias = nn.Parameter(new_bias.to(conv.weight.device), requires_grad=False)
    else:
        conv.bias.copy_(new_bias)


# Declarations: each module that the transform changes says how in its ``inference_form`` (layers.py);
# the functions below apply them by path and never look inside a block themselves.

def _declarations(model: nn.Module) -> list[tuple[str, nn.Module, InferenceForm]]:
    return [(name, m, m.inference_form) for name, m in model.named_modules()
            if isinstance(getattr(m, "inference_form", None), InferenceForm)]


def _declared(model: nn.Module, owner: str, block: nn.Module, path: str, kinds: tuple[type, ...]
              ) -> tuple[str, nn.Module]:
    """(full path, module) of a path a block declares, checked to exist and to be of ``kinds``."""
    full = resolve_path(owner, path)
    try:
        module = model.get_submodule(full)
    except AttributeError:
        module = None
    if not isinstance(module, kinds):
        found = "nothing" if module is None else type(module).__name__
        raise ValueError(f"{type(block).__name__} '{owner}' declares '{path}' in its inference_form, but that is "
                         f"{found}, not a {' or '.join(k.__name__ for k in kinds)}")
    return full, module


def _replace(model: nn.Module, path: str, new: nn.Module) -> nn.Module:
    """Put ``new`` at ``path`` (its parent's child of that name): module paths, and so state-dict keys,
    the layer table and the spike recorder's names, stay those of the original."""
    parent, _, child = path.rpartition(".")
    setattr(model.get_submodule(parent), child, new)
    return new


def _fold_all_batchnorms(model: nn.Module) -> int:
    """Fold each declared (conv, BN) pair; a BatchNorm no block declares is an error, not a guess."""
    pairs = []
    for owner, block, form in _declarations(model):
        for conv_path, bn_path in form.batchnorm_folds:
            conv = _declared(model, owner, block, conv_path, _CONVS)[1]
            pairs.append((conv, *_declared(model, owner, block, bn_path, _BNS)))
    declared = {path for _, path, _ in pairs}
    if len(declared) != len(pairs):
        raise ValueError("a BatchNorm is declared in more than one inference_form.batchnorm_folds")
    undeclared = [name for name, m in model.named_modules() if isinstance(m, _BNS) and name not in declared]
    if undeclared:
        raise ValueError(f"BatchNorm '{undeclared[0]}' is in no module's inference_form.batchnorm_folds "
                         f"({len(undeclared)} undeclared): declare the conv it follows")
    for conv, path, bn in pairs:
        fold_batchnorm(conv, bn)
        _replace(model, path, nn.Identity())
    return len(pairs)


def _fuse_neurons(model: nn.Module, out_dtype: torch.dtype | None) -> dict[str, FusedNILIF]:
    fused: dict[str, FusedNILIF] = {}
    for name, module in list(model.named_modules()):
        if isinstance(module, NILIF) and not isinstance(module, FusedNILIF):
            fused[name] = _replace(model, name, FusedNILIF.from_neuron(module, out_dtype))
    return fused


_FUSED_PRODUCTS = ((KeyValueProduct, FusedKeyValueProduct), (QueryProduct, FusedQueryProduct))


@torch.no_grad()
def _fold_neuron_scales(model: nn.Module, neurons: dict[str, FusedNILIF]) -> None:
    """Move each neuron's 1/D into the weights of the convs it feeds, or the factor of the product it feeds."""
    modules = dict(model.named_modules())
    products = {name for name, m in modules.items() if isinstance(m, (KeyValueProduct, QueryProduct))}
    for layer_name, feeder in feeder_map(model).items():
        layer = modules[layer_name]
        if isinstance(layer, _CONVS) and feeder is not None:
            layer.weight.mul_(1.0 / neurons[feeder].levels)
    for owner, block, form in _declarations(model):
        for product_path, neuron_paths in form.product_scales:
            path, product = _declared(model, owner, block, product_path, (KeyValueProduct, QueryProduct))
            if path not in products:
                raise ValueError(f"attention product '{path}' is declared in more than one product_scales")
            levels = math.prod(_declared(model, owner, block, n, (FusedNILIF,))[1].levels for n in neuron_paths)
            fused_cls = next(f for kind, f in _FUSED_PRODUCTS if isinstance(product, kind))
            _replace(model, path, fused_cls.from_product(product, levels))
            products.remove(path)
    if products:
        raise ValueError(f"attention product '{min(products)}' is in no module's inference_form.product_scales")


def _declared_paths(model: nn.Module, field: str) -> set[str]:
    return {resolve_path(owner, p) for owner, _, form in _declarations(model) for p in getattr(form, field)}


@torch.no_grad()
def _to_bf16_synapses(model: nn.Module) -> None:
    """bf16 weights for every conv fed by spikes; the stem (real pixels) and the declared ``fp32_weights``
    (the head's output convs) stay fp32.

    Residual sums, the SDSA products and everything the tracker decodes stay fp32; the neurons round
    (exactly, see FusedNILIF.forward) and hand the integers 0..D, exact in bf16, to the next conv.
    Convs declared in ``fp32_outputs`` hand their output to the residual stream in fp32; the rest feed a neuron.
    """
    keep_fp32 = _declared_paths(model, "fp32_weights")
    to_residual = _declared_paths(model, "fp32_outputs")
    modules = dict(model.named_modules())
    for name, feeder in feeder_map(model).items():
        if not isinstance(modules[name], (SynConv1d, SynConv2d)):
            continue
        conv = _replace(model, name, _casting(modules[name]))
        if feeder is not None and name not in keep_fp32:
            conv.to(torch.bfloat16)
            if name not in to_residual:
                conv.output_dtype = None


def fuse_for_inference(model: nn.Module, channels_last: bool = False, inplace: bool = False,
                       precision: str = "fp32") -> nn.Module:
    """The inference transform (module docstring). Returns the fused network in eval mode.

    ``inplace=False`` (the default) leaves ``model`` untouched and works on a deep copy.
    ``precision="bf16"`` runs the spike-fed convs in bf16 (see :func:`_to_bf16_synapses`); whether the
    CPU is fit for it is the caller's check (``sbmvtrack.tracking.backends``).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got '{precision}'")
    if not inplace:
        model = copy.deepcopy(model)
    if any(isinstance(m, FusedNILIF) for m in model.modules()):
        raise ValueError("fuse_for_inference: this network is already fused")
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    _fold_all_batchnorms(model)
    neurons = _fuse_neurons(model, torch.bfloat16 if precision == "bf16" else None)
    _fold_neuron_scales(model, neurons)
    for name, m in list(model.named_modules()):
        if type(m) is SynConv1d:
            _replace(model, name, CastingSynConv1d.from_conv(m))
    if precision == "bf16":
        _to_bf16_synapses(model)
    if channels_last:
        model.to(memory_format=torch.channels_last)
        for name, feeder in feeder_map(model).items():
            stem = modules_by_name(model)[name]
            if feeder is None and isinstance(stem, SynConv2d):
                _replace(model, name, CastingSynConv2d.from_conv(stem)).input_format = torch.channels_last
    model.fused_for_inference = True
    model.channels_last = channels_last
    model.precision = precision
    return model


def modules_by_name(model: nn.Module) -> dict[str, nn.Module]:
    return dict(model.named_modules())


def is_fused(model: nn.Module) -> bool:
    return bool(getattr(model, "fused_for_inference", False))
