"""Compute accounting, the one source of truth for MACs and spikes (used by EWSB and the energy report).

* The **layer table** lists every synaptic layer (convs, token-wise linears and the two SDSA products),
  the NI-LIF neuron that feeds it and its dense MACs per frame at the model's real input sizes
  (k^2 * C_in * C_out * H_out * W_out / groups for convs). The stem is the only layer fed real values
  (``fed_by`` is None); it is charged as MAC, every other layer as AC.
  For kᵀv the key spikes select which rows of v are accumulated, so the product is charged at the
  key neuron's rate; q(kᵀv) is charged at the query neuron's rate.
* The **spike recorder** collects each neuron's mean normalized firing rate r_l = mean(S) in [0, 1]
  (differentiably for EWSB, or cheaply as detached sums for reports). A neuron that runs several times
  inside one recording (e.g. one sub-batch per RPM canvas orientation) is averaged over all its elements.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from sbmvtrack.models.espikeformer import STAGE_OF_PREFIX
from sbmvtrack.models.layers import KeyValueProduct, QueryProduct, SynConv1d, SynConv2d, feeder_map
from sbmvtrack.models.neuron import NILIF


@dataclass(frozen=True)
class LayerCost:
    name: str  # module path of the synaptic layer
    fed_by: str | None  # module path of the neuron feeding it; None for the stem (real-valued input)
    macs: int  # dense MACs for one frame (batch 1, all T timesteps)
    kind: str  # conv2d | conv1d | kv_product | q_product

    def to_dict(self) -> dict:
        return asdict(self)


def _dummy_inputs(model: nn.Module, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    cfg = model.cfg
    t, s = cfg.template_size, cfg.search_size
    return (torch.zeros(1, 3, t, t, device=device), torch.zeros(1, 3, t, t, device=device),
            torch.zeros(1, 3, s, s, device=device))


def layer_table(model: nn.Module) -> list[LayerCost]:
    """Dense per-frame MACs of every synaptic layer, measured by one batch-1 forward pass in eval mode."""
    feeders = feeder_map(model)
    modules = dict(model.named_modules())
    costs: dict[str, tuple[int, str]] = {}
    handles = []

    def hook(name: str):
        def record(module: nn.Module, inputs: tuple, output: Tensor) -> None:
            if isinstance(module, (SynConv2d, SynConv1d)):
                macs, kind = module.dense_macs(output), "conv2d" if isinstance(module, SynConv2d) else "conv1d"
            elif isinstance(module, KeyValueProduct):
                macs, kind = module.dense_macs(output, inputs[0].shape[-1] * inputs[0].shape[-2]), "kv_product"
            else:  # QueryProduct: inner dimension = per-head query width
                macs, kind = module.dense_macs(output, inputs[1].shape[-2]), "q_product"
            prev = costs.get(name, (0, kind))[0]
            costs[name] = (prev + macs, kind)
        return record

    for name, module in modules.items():
        if isinstance(module, (SynConv2d, SynConv1d, KeyValueProduct, QueryProduct)):
            if name not in feeders:
                raise RuntimeError(f"synaptic layer '{name}' has no declared feeding neuron")
            handles.append(module.register_forward_hook(hook(name)))
    was_training = model.training
    spike_modes = {m: m.spike_mode for m in model.modules() if isinstance(m, NILIF)}
    try:
        model.eval()
        for m in spike_modes:
            m.spike_mode = False
        device = next(model.parameters()).device
        with torch.no_grad():
            model(*_dummy_inputs(model, device))
    finally:
        for h in handles:
            h.remove()
        model.train(was_training)
        for m, mode in spike_modes.items():
            m.spike_mode = mode
    return [LayerCost(name, feeders[name], macs, kind) for name, (macs, kind) in costs.items()]


def neuron_costs(table: list[LayerCost]) -> dict[str, int]:
    """C_l of EWSB: the dense MACs of all layers fed by neuron l (the stem has no neuron and is left out)."""
    out: dict[str, int] = {}
    for row in table:
        if row.fed_by is not None:
            out[row.fed_by] = out.get(row.fed_by, 0) + row.macs
    return out


StatFn = Callable[[Tensor], Tensor]


class SpikeRecorder:
    """Context manager collecting every NI-LIF neuron's firing rate (and optional element-wise stats).

    ``rates()`` returns name -> mean(S) on the normalized 0..1 scale: device tensors when
    ``differentiable`` is True (graph-connected unless ``track_grad`` is False, which monitors without
    a host copy and without gradient), plain floats otherwise. ``stats={"sat": fn}`` also averages ``fn(S)``
    (element-wise) per neuron; read it with ``stat("sat")``.

    Sums stay on the model's device while recording; the plain-float ``rates()`` / ``stat()`` read
    all neurons with one device-to-host copy, and ``rate_vector()`` gives them as one device tensor
    (no copy at all) for callers that accumulate over frames.
    """

    def __init__(self, model: nn.Module, differentiable: bool = False,
                 stats: dict[str, StatFn] | None = None, track_grad: bool = True) -> None:
        self.neurons = {name: m for name, m in model.named_modules() if isinstance(m, NILIF)}
        self.differentiable = differentiable
        self.track_grad = differentiable and track_grad
        self.stat_fns = stats or {}
        self._names = {m: name for name, m in self.neurons.items()}
        self.reset()

    def reset(self) -> None:
        self._sums: dict[str, Tensor] = {}
        self._counts: dict[str, int] = {}
        self._stat_sums: dict[str, dict[str, Tensor]] = {k: {} for k in self.stat_fns}

    def _on_spike(self, neuron: NILIF, s: Tensor) -> None:
        name = self._names[neuron]
        src = s if self.track_grad else s.detach()
        total = src.sum(dtype=torch.float32) if src.dtype != torch.float64 else src.sum()
        self._sums[name] = self._sums[name] + total if name in self._sums else total
        self._counts[name] = self._counts.get(name, 0) + s.numel()
        for key, fn in self.stat_fns.items():
            value = fn(src).sum()
            bucket = self._stat_sums[key]
            bucket[name] = bucket[name] + value if name in bucket else value

    def __enter__(self) -> SpikeRecorder:
        for m in self.neurons.values():
            if m.recorder is not None:
                raise RuntimeError("another SpikeRecorder is already attached to this model")
            m.recorder = self._on_spike
        return self

    def __exit__(self, *exc) -> None:
        for m in self.neurons.values():
            m.recorder = None

    def rates(self) -> dict[str, Tensor] | dict[str, float]:
        if self.differentiable:
            return {n: self._sums[n] / self._counts[n] for n in self._sums}
        return _as_floats(self._sums, self._counts)

    def rate_vector(self) -> tuple[list[str], Tensor]:
        """(neuron names, their mean(S) as one tensor on the device), without a host copy.

        float64 (float32 on MPS, which has no float64): the same values ``rates()`` gives.
        """
        names = list(self._sums)
        if not names:
            return [], torch.zeros(0, dtype=torch.float64)
        device = self._sums[names[0]].device
        dtype = torch.float32 if device.type == "mps" else torch.float64
        sums = torch.stack([self._sums[n].detach().reshape(()).to(dtype) for n in names])
        counts = torch.tensor([self._counts[n] for n in names], dtype=dtype)
        return names, sums / counts.to(device, non_blocking=True)

    def stat(self, key: str) -> dict[str, Tensor] | dict[str, float]:
        sums = self._stat_sums[key]
        if self.differentiable:
            return {n: sums[n] / self._counts[n] for n in sums}
        return _as_floats(sums, self._counts)


def _as_floats(sums: dict[str, Tensor], counts: dict[str, int]) -> dict[str, float]:
    """sum / count per neuron as floats, read from the device in one copy."""
    if not sums:
        return {}
    values = torch.stack([v.detach().reshape(()).to(torch.float64) for v in sums.values()]).tolist()
    return {n: v / counts[n] for n, v in zip(sums, values, strict=True)}


def stage_of(layer_name: str) -> str:
    """'backbone.block3.2.attn.q_conv.0' -> 'stage4'; head and others keep their top-level name."""
    parts = layer_name.split(".")
    if parts[0] == "backbone" and len(parts) > 1:
        return STAGE_OF_PREFIX.get(parts[1], parts[1])
    return parts[0]
