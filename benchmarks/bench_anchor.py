"""The ANN anchor: a ViT-tiny one-stream tracker forward beside SBMVTrack-S and SBMVTrack, in one run.

The anchor has the shape of OSTrack's ViT one-stream tracker with a DeiT-tiny backbone, as ORTrack-DeiT
uses it (architectures from their papers: Ye et al., ECCV 2022, "Joint Feature Learning and Relation
Modeling for Tracking: A One-Stream Framework"; Touvron et al., ICML 2021, DeiT-Ti):

- patch embedding: a 16x16 / stride 16 conv to width 192, on the 128 px template (64 tokens) and the
  256 px search region (256 tokens), each with its own learned position embedding;
- the 320 tokens concatenated and run through 12 pre-norm transformer blocks (width 192, 3 heads of
  64, MLP ratio 4, GELU), then a final LayerNorm;
- the search tokens as a 16x16 map into a centre head (OSTrack's CENTER head: three branches of
  conv3x3 + BN + ReLU, 192 -> 256 -> 128 -> 64 -> 32, then a 1x1 conv to the score (1), size (2) and
  offset (2) maps; sigmoid on score and size).

Random weights (speed does not depend on them), written here from that description: no dependency.
The anchor is called like an SBMVTrack network, ``anchor(z1, z2, x)`` -> score / size / offset maps
(z2 is ignored: one template), so the same :class:`OnlineTracker` runs it end to end with the same
crops, frames and decoding. bf16: the module and its inputs in bfloat16 (PyTorch's CPU kernels; fast
only where the CPU has bf16 matrix units).

    python benchmarks/bench_anchor.py --threads 2 [--runs 20]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from sbmvtrack.foundation.runtime import apply_policy, set_wait_policy

if __name__ == "__main__":
    set_wait_policy()  # first: torch's OpenMP runtime reads the wait policy once, when torch loads it

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sbmvtrack.foundation.config.loading import load_config
from sbmvtrack.foundation.timing import hardware_stamp
from sbmvtrack.models import build_model
from sbmvtrack.tracking.speed import time_side_by_side

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
WIDTH, DEPTH, HEADS, PATCH, MLP_RATIO = 192, 12, 3, 16, 4
TEMPLATE, SEARCH = 128, 256
HEAD_CHANNELS = 256


class Block(nn.Module):
    """Pre-norm transformer block: x + MHSA(LN(x)), then x + MLP(LN(x))."""

    def __init__(self, dim: int, heads: int, mlp_ratio: int) -> None:
        super().__init__()
        self.heads = heads
        self.norm1, self.norm2 = nn.LayerNorm(dim, eps=1e-6), nn.LayerNorm(dim, eps=1e-6)
        self.qkv, self.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        self.fc1, self.fc2 = nn.Linear(dim, mlp_ratio * dim), nn.Linear(mlp_ratio * dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        b, n, c = x.shape
        q, k, v = self.qkv(self.norm1(x)).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        attn = F.scaled_dot_product_attention(q, k, v)  # softmax(q k^T / sqrt(d)) v
        x = x + self.proj(attn.transpose(1, 2).reshape(b, n, c))
        return x + self.fc2(F.gelu(self.fc1(self.norm2(x))))


def _branch(cin: int, channels: int, out: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for c in (channels, channels // 2, channels // 4, channels // 8):
        layers += [nn.Conv2d(cin, c, 3, padding=1), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
        cin = c
    return nn.Sequential(*layers, nn.Conv2d(cin, out, 1))


class ViTTinyTracker(nn.Module):
    """The anchor (module docstring); ``forward(z1, z2, x)`` like an SBMVTrack network."""

    def __init__(self, template: int = TEMPLATE, search: int = SEARCH) -> None:
        super().__init__()
        self.feat = search // PATCH
        self.patch_embed = nn.Conv2d(3, WIDTH, PATCH, stride=PATCH)
        self.pos_z = nn.Parameter(torch.randn(1, (template // PATCH) ** 2, WIDTH) * 0.02)
        self.pos_x = nn.Parameter(torch.randn(1, self.feat**2, WIDTH) * 0.02)
        self.blocks = nn.ModuleList(Block(WIDTH, HEADS, MLP_RATIO) for _ in range(DEPTH))
        self.norm = nn.LayerNorm(WIDTH, eps=1e-6)
        self.score, self.size, self.offset = (_branch(WIDTH, HEAD_CHANNELS, n) for n in (1, 2, 2))

    def forward(self, z1: Tensor, z2: Tensor, x: Tensor) -> dict[str, Tensor]:
        dtype = self.patch_embed.weight.dtype
        z = self.patch_embed(z1.to(dtype)).flatten(2).transpose(1, 2) + self.pos_z
        s = self.patch_embed(x.to(dtype)).flatten(2).transpose(1, 2) + self.pos_x
        tokens = torch.cat([z, s], dim=1)
        for block in self.blocks:
            tokens = block(tokens)
        search = self.norm(tokens)[:, z.shape[1]:]
        fmap = search.transpose(1, 2).reshape(x.shape[0], WIDTH, self.feat, self.feat)
        return {"score_map": torch.sigmoid(self.score(fmap)).float(),
                "size_map": torch.sigmoid(self.size(fmap)).float(), "offset_map": self.offset(fmap).float()}


def macs(model: ViTTinyTracker) -> int:
    """Multiply-accumulates of one forward (convs, linears and the two attention products)."""
    counted = 0
    hooks = []

    def conv(m, i, o):
        nonlocal counted
        counted += o.numel() * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1]

    def linear(m, i, o):
        nonlocal counted
        counted += o.numel() * m.in_features

    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(conv))
        elif isinstance(m, nn.Linear):
            hooks.append(m.register_forward_hook(linear))
    with torch.inference_mode():
        model(*anchor_inputs())
    for h in hooks:
        h.remove()
    tokens = (TEMPLATE // PATCH) ** 2 + (SEARCH // PATCH) ** 2
    return counted + DEPTH * 2 * tokens * tokens * WIDTH  # q k^T and attn v


def anchor_inputs(seed: int = 0) -> tuple[Tensor, Tensor, Tensor]:
    g = torch.Generator().manual_seed(seed)
    return tuple(torch.randn(1, 3, n, n, generator=g) for n in (TEMPLATE, TEMPLATE, SEARCH))  # type: ignore


def build_anchors(precisions: tuple[str, ...] = ("fp32", "bf16")) -> dict[str, nn.Module]:
    """label -> the anchor in eval mode at each precision (same seeded weights)."""
    torch.manual_seed(0)
    fp32 = ViTTinyTracker().eval()
    out: dict[str, nn.Module] = {}
    for p in precisions:
        model = fp32 if p == "fp32" else ViTTinyTracker().eval()
        if p == "bf16":
            model.load_state_dict(fp32.state_dict())
            model.to(torch.bfloat16)
        for param in model.parameters():
            param.requires_grad_(False)
        out[f"vit-tiny anchor {p}"] = model
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="timed calls per figure (after 3 warm-up calls)")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: the cores)")
    args = parser.parse_args()
    apply_policy(args.threads)
    load_before = os.getloadavg()[0]
    from sbmvtrack.tracking.backends import build_backend

    entries: dict[str, tuple[object, nn.Module]] = {}
    for name, label in (("sbmvtrack_s", "SBMVTrack-S"), ("sbmvtrack", "SBMVTrack")):
        cfg = load_config(CONFIG_DIR / f"{name}.yaml")
        torch.manual_seed(0)
        entries[f"{label} eager fused fp32"] = (cfg, build_backend(build_model(cfg.model).eval(), "eager"))
    cfg_s = entries["SBMVTrack-S eager fused fp32"][0]
    for label, anchor in build_anchors().items():
        entries[label] = (cfg_s, anchor)
    rows = time_side_by_side(entries, args.runs, args.runs)
    anchor = build_anchors(("fp32",))["vit-tiny anchor fp32"]
    load = {"before": load_before, "after": os.getloadavg()[0]}
    print(json.dumps({"benchmark": "anchor", "anchor_macs": macs(anchor),
                      "anchor_params": sum(p.numel() for p in anchor.parameters()),
                      "hardware": hardware_stamp(torch.device("cpu"), seed=0), "load_average_1min": load, "rows": rows},
                     indent=1))


if __name__ == "__main__":
    main()
