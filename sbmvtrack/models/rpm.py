"""RPM, the randomized patch module (after SpikeFET): one canvas for Z1, Z2 and X.

The two templates (t x t) and the search region (s x s, s = 2t) are pasted with no gaps into one
canvas, either s x (t+s) (templates stacked in a t-wide column beside the search) or (t+s) x s
(templates side by side in a row above or below it). The convolution stages run on the whole
canvas, so no region sees zero padding at a border it shares with another region; at stride 16 the
canvas holds exactly (t/16)^2 * 2 + (s/16)^2 tokens, which are cut out again per region.

Learnable positional embeddings (one for the search grid, one shared by both template grids) and
type embeddings (search, z1, z2) are added at each region's place before the transformer stages.

Layouts: training draws one per sample from LAYOUTS; evaluation uses a fixed layout
(``column_left``: Z1 top-left, Z2 below it, X on the right) so that results are repeatable.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from sbmvtrack.foundation.config.schema import RPM_LAYOUTS

STRIDE = 16


@dataclass(frozen=True)
class Placement:
    """Top-left corners (in tokens) of each region and the canvas size, for one layout."""

    canvas: tuple[int, int]  # (rows, cols) in tokens
    z1: tuple[int, int]
    z2: tuple[int, int]
    x: tuple[int, int]


def _placements(t: int, s: int) -> dict[str, Placement]:
    """t, s: template and search sizes in tokens (s == 2 t)."""
    col, row = (s, t + s), (t + s, s)
    return {
        "column_left": Placement(col, (0, 0), (t, 0), (0, t)),
        "column_left_swap": Placement(col, (t, 0), (0, 0), (0, t)),
        "column_right": Placement(col, (0, s), (t, s), (0, 0)),
        "column_right_swap": Placement(col, (t, s), (0, s), (0, 0)),
        "row_top": Placement(row, (0, 0), (0, t), (t, 0)),
        "row_top_swap": Placement(row, (0, t), (0, 0), (t, 0)),
        "row_bottom": Placement(row, (s, 0), (s, t), (0, 0)),
        "row_bottom_swap": Placement(row, (s, t), (s, 0), (0, 0)),
    }


LAYOUTS = RPM_LAYOUTS  # the config names them; _placements gives each its geometry
REGIONS = ("z1", "z2", "x")


class RandomizedPatchModule(nn.Module):
    """Canvas assembly, token cut-out, and the position / type embeddings."""

    def __init__(self, template_size: int, search_size: int, dim: int, train_layout: str = "random",
                 eval_layout: str = "column_left", init_std: float = 0.02) -> None:
        super().__init__()
        if template_size % STRIDE or search_size % STRIDE:
            raise ValueError(f"RPM: template {template_size} and search {search_size} must be multiples of 16")
        if search_size != 2 * template_size:
            raise ValueError(f"RPM: a gapless canvas needs search_size == 2 * template_size, got "
                             f"{search_size} and {template_size}")
        for name in (eval_layout,) + (() if train_layout == "random" else (train_layout,)):
            if name not in LAYOUTS:
                raise ValueError(f"RPM: unknown layout '{name}' (known: random, {', '.join(LAYOUTS)})")
        self.t_px, self.s_px = template_size, search_size
        self.t, self.s = template_size // STRIDE, search_size // STRIDE
        self.train_layout, self.eval_layout = train_layout, eval_layout
        self.placements = _placements(self.t, self.s)
        self.pos_search = nn.Parameter(torch.zeros(1, dim, self.s, self.s))
        self.pos_template = nn.Parameter(torch.zeros(1, dim, self.t, self.t))
        self.type_embed = nn.Parameter(torch.zeros(3, dim, 1, 1))  # order: search, z1, z2
        for p in (self.pos_search, self.pos_template, self.type_embed):
            nn.init.trunc_normal_(p, std=init_std)

    def sample_layouts(self, batch: int, generator: torch.Generator | None = None,
                       orientation_generator: torch.Generator | None = None) -> list[str]:
        """One layout per sample, uniform over LAYOUTS. With ``orientation_generator`` the canvas
        orientation (column or row) comes from that stream and the placement within it from
        ``generator``: processes that share the first stream run the same sub-batch shapes (SyncBN)."""
        if not self.training:
            return [self.eval_layout] * batch
        if self.train_layout != "random":
            return [self.train_layout] * batch
        if orientation_generator is None:
            idx = torch.randint(len(LAYOUTS), (batch,), generator=generator)
            return [LAYOUTS[i] for i in idx.tolist()]
        per_orientation = len(LAYOUTS) // 2  # LAYOUTS lists the column layouts, then the row layouts
        orientation = torch.randint(2, (batch,), generator=orientation_generator)
        placement = torch.randint(per_orientation, (batch,), generator=generator)
        return [LAYOUTS[o * per_orientation + p] for o, p in zip(orientation.tolist(), placement.tolist(), strict=True)]

    def _size(self, region: str) -> int:
        return self.s if region == "x" else self.t

    def paste(self, z1: Tensor, z2: Tensor, x: Tensor, layout: str) -> Tensor:
        """Images (B, C, *) of one layout -> one pixel canvas (B, C, H, W)."""
        place = self.placements[layout]
        rows, cols = place.canvas
        canvas = x.new_zeros(x.shape[0], x.shape[1], rows * STRIDE, cols * STRIDE)
        for region, img in zip(REGIONS, (z1, z2, x), strict=True):
            r, c = getattr(place, region)
            n = self._size(region) * STRIDE
            canvas[:, :, r * STRIDE : r * STRIDE + n, c * STRIDE : c * STRIDE + n] = img
        return canvas

    def embedding(self, layout: str) -> Tensor:
        """Position + type embeddings laid out on the token canvas of ``layout``: (1, C, rows, cols)."""
        place = self.placements[layout]
        parts = {
            "x": self.pos_search + self.type_embed[0],
            "z1": self.pos_template + self.type_embed[1],
            "z2": self.pos_template + self.type_embed[2],
        }
        emb = self.pos_search.new_zeros(1, self.pos_search.shape[1], *place.canvas)
        for region in REGIONS:
            r, c = getattr(place, region)
            n = self._size(region)
            emb[:, :, r : r + n, c : c + n] = parts[region]
        return emb

    def cut(self, tokens: Tensor, layout: str) -> dict[str, Tensor]:
        """Token canvas -> the (B, C, n, n) tokens of each region."""
        return {region: self.cut_region(tokens, layout, region) for region in REGIONS}

    def cut_region(self, features: Tensor, layout: str, region: str, scale: int = 1) -> Tensor:
        """One region of a feature canvas at ``scale`` cells per token (2: the stride-8 canvas)."""
        r, c = getattr(self.placements[layout], region)
        n = self._size(region) * scale
        return features[:, :, r * scale : r * scale + n, c * scale : c * scale + n]

    def orientation(self, layout: str) -> tuple[int, int]:
        if layout not in self.placements:
            raise ValueError(f"RPM: unknown layout '{layout}' (known: {', '.join(self.placements)})")
        return self.placements[layout].canvas
