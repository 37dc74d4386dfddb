"""SegFormer Mix Transformer (MiT) encoder, variants B0–B5 (Xie et al. 2021).

Shared building block: PotCrackSeg runs two of these (RGB and depth); a new fusion variant can reuse it.
`build_mit(variant)` returns a `MixTransformer` whose `forward(x)` gives the four stage maps at 1/4, 1/8,
1/16 and 1/32 of the input (B×C_i×H_i×W_i).

Structure per stage i, as SegFormer: overlapping patch embedding (conv 7×7/4 pad 3 at stage 1, conv 3×3/2
pad 1 after, each + LayerNorm eps 1e-5) → `depths[i]` pre-norm blocks (LayerNorm eps 1e-6; efficient
self-attention whose keys/values come from a map reduced by a R×R/R conv + LayerNorm eps 1e-5 when R > 1;
Mix-FFN Linear → depthwise 3×3 conv → GELU → Linear; stochastic depth on both residual branches) →
LayerNorm eps 1e-6 → tokens reshaped to the stage's grid.

Parameter names follow the SegFormer authors' classification checkpoints (`mit_bX.pth`:
`patch_embed1.proj.weight`, `block1.0.attn.q.weight`, `block1.0.attn.sr.weight`,
`block1.0.mlp.dwconv.dwconv.weight`, `norm1.weight`, …), so those files load with no renaming (`head.*`,
the 1000-class classifier, is dropped). The mmseg-1.x re-keyed layout (`layers.0.0.projection…`) is not
mapped. Weights come only from a local file (`pretrained:`); nothing is downloaded.

The "tiny" variant (widths 16/32/64/128, one block per stage) is NOT a paper variant: it exists so smoke
tests and CPU runs finish in seconds. Widths, depths, heads and reduction ratios can also be overridden
one by one (`build_mit("b0", embed_dims=[...])`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import torch.nn.functional as F
from torch import Tensor, nn

from luseg.errors import LusegError
from luseg.nn.weights import load_weights


@dataclass(frozen=True)
class MitConfig:
    embed_dims: tuple[int, ...]
    depths: tuple[int, ...]
    num_heads: tuple[int, ...] = (1, 2, 5, 8)
    sr_ratios: tuple[int, ...] = (8, 4, 2, 1)
    mlp_ratio: int = 4


_WIDE = (64, 128, 320, 512)
# The SegFormer paper's B0–B5 widths and depths; "tiny" is this project's CPU/CI variant, not a paper variant.
MIT_VARIANTS: dict[str, MitConfig] = {
    "b0": MitConfig((32, 64, 160, 256), (2, 2, 2, 2)),
    "b1": MitConfig(_WIDE, (2, 2, 2, 2)),
    "b2": MitConfig(_WIDE, (3, 4, 6, 3)),
    "b3": MitConfig(_WIDE, (3, 4, 18, 3)),
    "b4": MitConfig(_WIDE, (3, 8, 27, 3)),
    "b5": MitConfig(_WIDE, (3, 6, 40, 3)),
    "tiny": MitConfig((16, 32, 64, 128), (1, 1, 1, 1), num_heads=(1, 1, 2, 4)),
}


class DropPath(nn.Module):
    """Stochastic depth: drop the whole residual branch per sample with probability `p` (train only)."""

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        self.p = float(p)

    def forward(self, x: Tensor) -> Tensor:
        if self.p == 0.0 or not self.training:
            return x
        keep = 1.0 - self.p
        mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        return x * mask / keep

    def extra_repr(self) -> str:
        return f"p={self.p:.4f}"


class OverlapPatchEmbed(nn.Module):
    """Conv k×k / stride s with padding k//2 (overlapping patches), then LayerNorm over channels."""

    def __init__(self, in_chans: int, dim: int, kernel: int, stride: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_chans, dim, kernel, stride, kernel // 2)
        self.norm = nn.LayerNorm(dim, eps=1e-5)

    def forward(self, x: Tensor) -> tuple[Tensor, int, int]:
        x = self.proj(x)
        h, w = x.shape[-2:]
        return self.norm(x.flatten(2).transpose(1, 2)), h, w


class EfficientSelfAttention(nn.Module):
    """Multi-head attention whose keys/values come from a grid reduced R× per side."""

    def __init__(self, dim: int, num_heads: int, sr_ratio: int) -> None:
        super().__init__()
        if dim % num_heads:
            raise LusegError(f"MiT: width {dim} is not divisible by {num_heads} heads")
        self.num_heads = num_heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        self.sr_ratio = sr_ratio
        if sr_ratio > 1:
            self.sr = nn.Conv2d(dim, dim, sr_ratio, sr_ratio)
            self.norm = nn.LayerNorm(dim, eps=1e-5)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b, n, c = x.shape
        q = self.q(x).reshape(b, n, self.num_heads, c // self.num_heads).transpose(1, 2)
        if self.sr_ratio > 1:
            grid = x.transpose(1, 2).reshape(b, c, h, w)
            x = self.norm(self.sr(grid).flatten(2).transpose(1, 2))
        kv = self.kv(x).reshape(b, -1, 2, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        # Fused kernel; identical to softmax(q kᵀ · (C/h)^-0.5) v without dropout.
        out = F.scaled_dot_product_attention(q, kv[0], kv[1])
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class DepthwiseConv(nn.Module):
    """Depthwise 3×3 conv applied to tokens on their grid (the "Mix" of Mix-FFN)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, groups=dim)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        b, _, c = x.shape
        return self.dwconv(x.transpose(1, 2).reshape(b, c, h, w)).flatten(2).transpose(1, 2)


class MixFFN(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.dwconv = DepthwiseConv(hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        return self.fc2(self.act(self.dwconv(self.fc1(x), h, w)))


class MitBlock(nn.Module):
    def __init__(self, dim: int, num_heads: int, sr_ratio: int, mlp_ratio: int, drop_path: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = EfficientSelfAttention(dim, num_heads, sr_ratio)
        self.drop_path = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = MixFFN(dim, dim * mlp_ratio)

    def forward(self, x: Tensor, h: int, w: int) -> Tensor:
        x = x + self.drop_path(self.attn(self.norm1(x), h, w))
        return x + self.drop_path(self.mlp(self.norm2(x), h, w))


def linear_drop_path_rates(depths: Sequence[int], rate: float) -> list[list[float]]:
    """Upstream SegFormer: rates linearly spaced from 0 to `rate` over all blocks, split per stage."""
    total = sum(depths)
    # Plain Python (not torch.linspace) so building on the meta device works.
    flat = [rate * i / (total - 1) for i in range(total)] if total > 1 else [0.0] * total
    out, cur = [], 0
    for d in depths:
        out.append(flat[cur : cur + d])
        cur += d
    return out


class MixTransformer(nn.Module):
    """The four-stage MiT encoder; `forward(x)` returns [1/4, 1/8, 1/16, 1/32] feature maps."""

    def __init__(self, cfg: MitConfig, in_chans: int = 3, drop_path_rates: Sequence[Sequence[float]] = ()):
        super().__init__()
        if not (len(cfg.embed_dims) == len(cfg.depths) == len(cfg.num_heads) == len(cfg.sr_ratios) == 4):
            raise LusegError(f"MiT: embed_dims, depths, num_heads and sr_ratios need 4 entries each ({cfg})")
        rates = [list(r) for r in drop_path_rates] or linear_drop_path_rates(cfg.depths, 0.0)
        if [len(r) for r in rates] != list(cfg.depths):
            raise LusegError(f"MiT: drop-path rates {rates} do not match depths {cfg.depths}")
        self.config = cfg
        self.embed_dims = tuple(cfg.embed_dims)
        prev = in_chans
        for i, dim in enumerate(cfg.embed_dims):
            kernel, stride = (7, 4) if i == 0 else (3, 2)
            self.add_module(f"patch_embed{i + 1}", OverlapPatchEmbed(prev, dim, kernel, stride))
            blocks = [
                MitBlock(dim, cfg.num_heads[i], cfg.sr_ratios[i], cfg.mlp_ratio, rates[i][j])
                for j in range(cfg.depths[i])
            ]
            self.add_module(f"block{i + 1}", nn.ModuleList(blocks))
            self.add_module(f"norm{i + 1}", nn.LayerNorm(dim, eps=1e-6))
            prev = dim
        self.apply(_init_weights)

    def forward(self, x: Tensor) -> list[Tensor]:
        feats = []
        for i in range(1, 5):
            x, h, w = getattr(self, f"patch_embed{i}")(x)
            for block in getattr(self, f"block{i}"):
                x = block(x, h, w)
            x = getattr(self, f"norm{i}")(x)
            x = x.transpose(1, 2).reshape(x.shape[0], -1, h, w)
            feats.append(x)
        return feats


def _init_weights(m: nn.Module) -> None:
    """SegFormer's random init: trunc-normal 0.02 Linear, LayerNorm (1, 0), conv normal(0, √(2/fan_out))."""
    if isinstance(m, nn.Linear):
        nn.init.trunc_normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)
    elif isinstance(m, nn.Conv2d):
        fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
        nn.init.normal_(m.weight, 0.0, math.sqrt(2.0 / fan_out))
        if m.bias is not None:
            nn.init.zeros_(m.bias)


def segformer_filter(state: dict[str, Tensor], model: nn.Module) -> dict[str, Tensor]:
    """A SegFormer `mit_bX.pth` in this encoder's layout: the ImageNet classifier `head.*` dropped, and a
    3-channel stem made the channel mean for a 1-channel model (as for ResNet)."""
    state = {k: v for k, v in state.items() if not k.startswith("head.")}
    stem = "patch_embed1.proj.weight"
    if stem in state and state[stem].shape[1] == 3 and model.state_dict()[stem].shape[1] == 1:
        state[stem] = state[stem].mean(dim=1, keepdim=True)
    return state


def load_mit_weights(model: MixTransformer, path: str | Path) -> None:
    """Load a SegFormer `mit_bX.pth`: every encoder tensor must be present with its shape."""
    load_weights(
        model, path, file="pretrained MiT weights", target="the MiT variant", filter_fn=segformer_filter
    )


def mit_config(variant: str, **overrides: Sequence[int] | int) -> MitConfig:
    """The `MitConfig` of a named variant with fields overridden (embed_dims, depths, num_heads, sr_ratios, mlp_ratio)."""
    key = str(variant).lower().removeprefix("mit_")
    if key not in MIT_VARIANTS:
        raise LusegError(f"unknown MiT variant {variant!r} (known: {', '.join(MIT_VARIANTS)})")
    unknown = set(overrides) - {"embed_dims", "depths", "num_heads", "sr_ratios", "mlp_ratio"}
    if unknown:
        raise LusegError(f"MiT: unknown override(s) {sorted(unknown)}")
    fixed = {k: (int(v) if isinstance(v, int) else tuple(int(x) for x in v)) for k, v in overrides.items()}
    return replace(MIT_VARIANTS[key], **fixed)


def build_mit(
    variant: str = "b2",
    in_chans: int = 3,
    pretrained: str | Path | None = None,
    drop_path_rate: float = 0.1,
    drop_path_rates: Sequence[Sequence[float]] | None = None,
    **overrides: Sequence[int] | int,
) -> MixTransformer:
    """An MiT encoder by name (`b0`…`b5`, or the non-paper `tiny`), optionally with widths etc. overridden.

    `drop_path_rates` (one list per stage) replaces the linear 0…`drop_path_rate` schedule, e.g. for
    PotCrackSeg's constant stage-2 rate. `pretrained` is a local `mit_bX.pth` path.
    """
    cfg = mit_config(variant, **overrides)
    rates = (
        drop_path_rates if drop_path_rates is not None else linear_drop_path_rates(cfg.depths, drop_path_rate)
    )
    model = MixTransformer(cfg, in_chans=in_chans, drop_path_rates=rates)
    if pretrained:
        load_mit_weights(model, pretrained)
    return model
