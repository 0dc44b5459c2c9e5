"""SBMVTrack: E-SpikeFormer backbone + RPM + spiking centre head (the inference network).

Training-only parts (the MVTM masked branch, target-aware pooling and the projection head) live in
``sbmvtrack.losses``; this module holds only what the online tracker runs. The masked branch reuses
:meth:`SBMVTrack.forward_features` with the same weights.

Per-sample RPM layouts in training are grouped by canvas orientation (column or row) and each group
runs as its own sub-batch, since canvases of different shapes cannot share one tensor; BatchNorm
statistics are therefore per group in training mode. In eval mode every sample uses the fixed
``eval_layout``. With T > 1 timesteps the canvas is repeated T times along the batch (time-major,
T*B) so that each neuron integrates over time; outputs are averaged over T.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from sbmvtrack.foundation.config.schema import ModelConfig

from .espikeformer import ESpikeFormer, NeuronSpec, load_official_checkpoint
from .head import FineSearchInput, SpikingCenterHead, decode_boxes
from .neuron import set_spike_mode
from .rpm import REGIONS, RandomizedPatchModule


class SBMVTrack(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        if len(cfg.embed_dims) != 4 or len(cfg.depths) != 2:
            raise ValueError("model.embed_dims needs 4 widths and model.depths 2 block counts")
        self.cfg = cfg
        neuron = NeuronSpec(cfg.neuron_levels, cfg.timesteps, cfg.neuron_leak)
        self.backbone = ESpikeFormer(cfg.embed_dims, cfg.num_heads, cfg.mlp_ratio, cfg.depths, neuron)
        self.rpm = RandomizedPatchModule(cfg.template_size, cfg.search_size, self.backbone.token_dim,
                                         cfg.train_layout, cfg.eval_layout,
                                         cfg.embedding_init_std)
        self.head = SpikingCenterHead(self.backbone.out_dim, cfg.head_channels, neuron)
        # model.head_stride 8: the head also reads the stride-8 search features (None: the paper's stride 16)
        self.fine_input = (FineSearchInput(cfg.embed_dims[1], self.backbone.out_dim, neuron)
                           if cfg.head_stride == 8 else None)

    @property
    def feature_dim(self) -> int:
        return self.backbone.out_dim

    def sample_layouts(self, batch: int, generator: torch.Generator | None = None,
                       orientation_generator: torch.Generator | None = None) -> list[str]:
        return self.rpm.sample_layouts(batch, generator, orientation_generator)

    def _features_time_major(self, z1: Tensor, z2: Tensor, x: Tensor, layouts: list[str] | None
                             ) -> dict[str, Tensor]:
        """Region tokens as (T, B, C, n, n); with ``fine_input``, also ``x_fine``: the search region's
        stride-8 features (T, B, e1, 2n, 2n)."""
        batch = x.shape[0]
        layouts = layouts if layouts is not None else self.sample_layouts(batch)
        if len(layouts) != batch:
            raise ValueError(f"got {len(layouts)} layouts for a batch of {batch}")
        groups: dict[tuple[int, int], list[int]] = {}
        for i, name in enumerate(layouts):
            groups.setdefault(self.rpm.orientation(name), []).append(i)
        if len(groups) == 1:
            return self._forward_group(z1, z2, x, layouts)
        order = [i for idx in groups.values() for i in idx]
        parts = [self._forward_group(z1[idx], z2[idx], x[idx], [layouts[i] for i in idx]) for idx in groups.values()]
        inverse = torch.empty(batch, dtype=torch.long)
        inverse[torch.tensor(order)] = torch.arange(batch)
        inverse = inverse.to(x.device, non_blocking=True)  # a host-to-device copy that does not wait
        return {r: torch.cat([p[r] for p in parts], dim=1).index_select(1, inverse) for r in parts[0]}

    def _forward_group(self, z1: Tensor, z2: Tensor, x: Tensor, layouts: list[str]) -> dict[str, Tensor]:
        """Samples of one canvas shape (their region placements may differ)."""
        t = self.cfg.timesteps
        canvas = torch.cat([self.rpm.paste(z1[i : i + 1], z2[i : i + 1], x[i : i + 1], name)
                            for i, name in enumerate(layouts)])
        canvas = canvas.repeat(t, 1, 1, 1) if t > 1 else canvas
        fine, tokens = self.backbone.forward_conv_stages_keeping_stride8(canvas)  # fine: read by fine_input only
        emb = torch.cat([self.rpm.embedding(name) for name in layouts])
        tokens = tokens + (emb.repeat(t, 1, 1, 1) if t > 1 else emb)
        tokens = self.backbone.forward_transformer_stages(tokens)
        tokens = tokens.reshape(t, len(layouts), *tokens.shape[1:])
        cuts = [self.rpm.cut(tokens[:, i], name) for i, name in enumerate(layouts)]
        if self.fine_input is not None:
            fine = fine.reshape(t, len(layouts), *fine.shape[1:])
            for i, name in enumerate(layouts):
                cuts[i]["x_fine"] = self.rpm.cut_region(fine[:, i], name, "x", scale=2)
        return {r: torch.stack([c[r] for c in cuts], dim=1) for r in cuts[0]}

    def forward_features(self, z1: Tensor, z2: Tensor, x: Tensor, layouts: list[str] | None = None
                         ) -> dict[str, Tensor]:
        """Backbone on the RPM canvas, no head: the ``features`` dict of :meth:`forward`, region -> (B, C, n, n)."""
        feats = self._features_time_major(z1, z2, x, layouts)
        return {r: feats[r].mean(0) for r in REGIONS}

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor, layouts: list[str] | None = None) -> dict:
        feats = self._features_time_major(z1, z2, x, layouts)
        head_input = feats["x"].flatten(0, 1)
        if self.fine_input is not None:
            head_input = self.fine_input(head_input, feats["x_fine"].flatten(0, 1))
        out = self.head(head_input)
        t = self.cfg.timesteps
        if t > 1:
            maps = {k: v.reshape(t, -1, *v.shape[1:]).mean(0) for k, v in out.items() if k != "pred_boxes"}
            maps["pred_boxes"] = decode_boxes(maps["score_map"], maps["size_map"], maps["offset_map"])
            out = maps
        out["features"] = {r: feats[r].mean(0) for r in REGIONS}
        return out

    def set_spike_mode(self, enabled: bool) -> None:
        """Integer activations (training) or binary spike trains (spike-driven inference)."""
        set_spike_mode(self, enabled)


def build_model(cfg: ModelConfig, strict: bool = True) -> SBMVTrack:
    """The network of ``cfg``; with ``model.pretrained``, its backbone starts from that ImageNet checkpoint.

    The checkpoint's classifier is dropped; any other key it lacks or adds fails naming the keys, unless
    ``strict=False`` (then the report is logged and kept as ``model.backbone_load_report``).
    """
    model = SBMVTrack(cfg)
    if cfg.pretrained:
        model.backbone_load_report = load_official_checkpoint(model.backbone, cfg.pretrained, strict)
    return model
