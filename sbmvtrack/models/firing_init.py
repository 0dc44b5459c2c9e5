"""Data-dependent firing-band initialisation for an NI-LIF network trained from scratch.

At PyTorch's default initialisation a BatchNorm in eval mode divides by a running variance of 1,
whatever the real scale of its input; the integer neurons behind it then round nearly everything to 0
and a random-init network is silent from the second stage on. This pass (LSUV-style, for integer
spikes) fixes that on one batch of real inputs, in forward order and in a single forward pass:

- every BatchNorm's running statistics are set to the batch statistics of its input, so eval-mode
  outputs are normalized like training-mode ones;
- every neuron fed directly by a BatchNorm gets a shift added to that BatchNorm's bias so that its mean
  normalized spike value mean(S) equals ``target`` on the batch (found by bisection: mean(S) grows
  monotonically with the shift). Later layers see the calibrated outputs of earlier ones.

Neurons fed by a residual sum or by the attention product have no BatchNorm of their own; they fire
because their inputs are now normalized. ``init_firing_band`` returns every neuron's rate after the pass,
so the caller can check the band. It is applied only when training from scratch (``model.firing_init``);
over pretrained ImageNet weights the BatchNorm statistics are already meaningful and it is not applied.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .neuron import NILIF

_BN = (nn.BatchNorm1d, nn.BatchNorm2d)


def _mean_spike(u: Tensor, levels: int) -> float:
    return float(torch.clamp(torch.round(u), 0, levels).mean()) / levels


def shift_for_rate(u: Tensor, levels: int, target: float, iters: int = 30) -> float:
    """The shift d for which mean(clip(round(u + d), 0, D)) / D is closest to ``target`` (bisection)."""
    lo, hi = -float(levels) - float(u.max()), float(levels) - float(u.min())
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if _mean_spike(u + mid, levels) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


@torch.no_grad()
def init_firing_band(model: nn.Module, inputs: tuple[Tensor, ...], target: float = 0.15) -> dict[str, float]:
    """Calibrate ``model``'s BatchNorms on ``inputs`` (passed to ``model(*inputs)``); returns the rates.

    The model is left in eval mode. ``target`` is the mean normalized spike value (0..1) of every
    BatchNorm-fed neuron on the batch.
    """
    if not 0.0 < target < 1.0:
        raise ValueError(f"firing-band target must be in (0, 1), got {target}")
    model.eval()
    bn_of_output: dict[int, tuple[Tensor, nn.Module]] = {}  # keeps outputs alive: ids stay unique
    rates: dict[str, float] = {}
    names = {m: n for n, m in model.named_modules()}
    handles = []

    def calibrate_bn(bn: nn.Module, args: tuple[Tensor, ...], _out: Tensor) -> Tensor:
        x = args[0]
        dims = [d for d in range(x.dim()) if d != 1]
        mean, var = x.mean(dims), x.var(dims, unbiased=False)
        bn.running_mean.copy_(mean)
        bn.running_var.copy_(var)
        out = F.batch_norm(x, bn.running_mean, bn.running_var, bn.weight, bn.bias, False, 0.0, bn.eps)
        bn_of_output[id(out)] = (out, bn)
        return out

    def place_in_band(neuron: NILIF, args: tuple[Tensor, ...]) -> tuple[Tensor, ...] | None:
        u = args[0]
        out, bn = bn_of_output.get(id(u), (None, None))
        if out is not u or bn.bias is None:
            return None
        shift = shift_for_rate(u, neuron.levels, target)
        bn.bias.add_(shift)
        return (u + shift,)

    def record(neuron: NILIF, _args: tuple[Tensor, ...], out: Tensor) -> None:
        rates[names[neuron]] = float(out.mean()) if isinstance(out, Tensor) else float(out.to_dense().mean())

    for m in model.modules():
        if isinstance(m, _BN):
            handles.append(m.register_forward_hook(calibrate_bn))
        elif isinstance(m, NILIF):
            handles.append(m.register_forward_pre_hook(place_in_band))
            handles.append(m.register_forward_hook(record))
    try:
        model(*inputs)
    finally:
        for h in handles:
            h.remove()
    return rates


def applies(model_cfg) -> bool:
    """The initialisation is for from-scratch training: on with ``model.firing_init``, never over pretrained."""
    return bool(model_cfg.firing_init) and not model_cfg.pretrained
