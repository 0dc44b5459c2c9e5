"""What every inference backend and the ONNX graph share: the network signature a backend runs, its
example inputs, and the output maps. Its own module so that ``backends`` imports ``onnx_graph`` and
neither needs the other back."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sbmvtrack.models.head import decode_boxes
from sbmvtrack.models.neuron import NILIF

MAP_KEYS = ("score_map", "size_map", "offset_map")


class InferenceNet(nn.Module):
    """(z1, z2, x) -> (score_map, size_map, offset_map): the part of the network a backend runs.

    ``with_spikes``: every neuron's integer activation follows the maps as an output, in
    ``neuron_names`` order (the export's parity check; not for tracking).
    """

    def __init__(self, model: nn.Module, with_spikes: bool = False) -> None:
        super().__init__()
        self.model = model
        self.with_spikes = with_spikes
        self.neuron_names = [n for n, m in model.named_modules() if isinstance(m, NILIF)] if with_spikes else []

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> tuple[Tensor, ...]:
        if not self.with_spikes:
            out = self.model(z1, z2, x)
            return tuple(out[k].float() for k in MAP_KEYS)
        modules = dict(self.model.named_modules())
        spikes: dict[str, Tensor] = {}
        handles = [modules[n].register_forward_hook(lambda m, i, o, n=n: spikes.setdefault(n, o))
                   for n in self.neuron_names]
        try:
            out = self.model(z1, z2, x)
        finally:
            for h in handles:
                h.remove()
        return tuple(out[k].float() for k in MAP_KEYS) + tuple(spikes[n].float() for n in self.neuron_names)


def with_boxes(score: Tensor, size: Tensor, offset: Tensor) -> dict[str, Tensor]:
    """The maps as the tracker reads them, plus the decoded boxes."""
    return {"score_map": score, "size_map": size, "offset_map": offset,
            "pred_boxes": decode_boxes(score, size, offset)}


def example_inputs(cfg, batch: int = 1, seed: int = 0) -> tuple[Tensor, Tensor, Tensor]:
    """Seeded (z1, z2, x) of the shapes of ``cfg`` (a ModelConfig)."""
    g = torch.Generator().manual_seed(seed)
    t, s = cfg.template_size, cfg.search_size
    return tuple(torch.randn(batch, 3, n, n, generator=g) for n in (t, t, s))  # type: ignore[return-value]
