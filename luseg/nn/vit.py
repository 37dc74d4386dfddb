"""Plain Vision Transformer (ViT-Ti/S/B/L, patch 16) with hooks for DPT-style decoders.

Shared building block: CLFT reads four intermediate token maps from it; a new fusion variant can reuse it.
Architecture as timm's `vit_*_patch16_384`: Conv2d patch embedding (kernel = stride = 16, bias),
a learned class token prepended, a learned position embedding added after prepending (it covers the cls
position), pre-norm blocks x += Attn(LN(x)); x += MLP(LN(x)) with LayerNorm eps 1e-6, one qkv Linear with
bias, exact-erf GELU, no dropout, no LayerScale.

Any input H, W divisible by 16 works, square or not: the stored position embedding (grid `img_size / 16`,
24×24 by default as for the 384-pixel checkpoints) is resampled to the input's grid bicubically with
antialiasing in float32, the cls entry kept apart (timm's `resample_abs_pos_embed`). At the stored grid the
embedding is used as is.

`forward_tokens(x, hooks)` returns the raw outputs of the hooked blocks, B×(1+h·w)×D with the cls token
first, before any final norm (what CLFT's forward hooks store). The final LayerNorm and the
1000-class head of a timm checkpoint are never used by the hooks, so they are not built here; a timm
state_dict loads with `norm.*` / `head.*` dropped and its position embedding resampled to `img_size` if
its grid differs. Weights only from a local file.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from luseg.errors import LusegError
from luseg.nn.mit import DropPath
from luseg.nn.weights import WeightsMismatch, load_weights

PATCH = 16


@dataclass(frozen=True)
class VitConfig:
    embed_dim: int
    depth: int
    num_heads: int
    mlp_ratio: int = 4


VIT_VARIANTS: dict[str, VitConfig] = {
    "tiny": VitConfig(192, 12, 3),
    "small": VitConfig(384, 12, 6),
    "base": VitConfig(768, 12, 12),
    "large": VitConfig(1024, 24, 16),
}


def default_hooks(depth: int) -> tuple[int, ...]:
    """Hooks at the end of each quarter of the blocks: 2/5/8/11 for 12 blocks, 5/11/17/23 for 24 (as CLFT)."""
    if depth < 4:
        raise LusegError(f"ViT: DPT-style hooks need at least 4 blocks (got {depth})")
    return tuple((depth * q) // 4 - 1 for q in (1, 2, 3, 4))


def resample_pos_embed(pos: Tensor, old_grid: tuple[int, int], new_grid: tuple[int, int]) -> Tensor:
    """[1, 1+h·w, D] → [1, 1+h'·w', D]: bicubic, antialiased, float32, cls entry untouched (as timm)."""
    if tuple(old_grid) == tuple(new_grid):
        return pos
    cls, grid = pos[:, :1], pos[:, 1:]
    d = grid.shape[-1]
    grid = grid.float().reshape(1, old_grid[0], old_grid[1], d).permute(0, 3, 1, 2)
    grid = F.interpolate(grid, size=tuple(new_grid), mode="bicubic", antialias=True, align_corners=False)
    grid = grid.permute(0, 2, 3, 1).reshape(1, new_grid[0] * new_grid[1], d).to(pos.dtype)
    return torch.cat([cls, grid], dim=1)


class PatchEmbed(nn.Module):
    def __init__(self, in_chans: int, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_chans, dim, PATCH, PATCH)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)  # row-major: token k at (k // w, k % w)


class Attention(nn.Module):
    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        if dim % num_heads:
            raise LusegError(f"ViT: width {dim} is not divisible by {num_heads} heads")
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        b, n, c = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.num_heads, c // self.num_heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # scale head_dim^-0.5, no dropout
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class Block(nn.Module):
    def __init__(self, dim: int, num_heads: int, mlp_ratio: int, drop_path: float) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, dim * mlp_ratio)
        self.drop_path = DropPath(drop_path)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.drop_path(self.attn(self.norm1(x)))
        return x + self.drop_path(self.mlp(self.norm2(x)))


class VisionTransformer(nn.Module):
    """ViT trunk without final norm / classifier; `forward_tokens(x, hooks)` gives the hooked block outputs."""

    def __init__(
        self,
        cfg: VitConfig,
        in_chans: int = 3,
        img_size: int | Sequence[int] = 384,
        drop_path_rate: float = 0.0,
    ) -> None:
        super().__init__()
        size = (img_size, img_size) if isinstance(img_size, int) else tuple(img_size)
        if size[0] % PATCH or size[1] % PATCH:
            raise LusegError(f"ViT: img_size {size} is not divisible by the patch size {PATCH}")
        self.config = cfg
        self.embed_dim = cfg.embed_dim
        self.grid = (size[0] // PATCH, size[1] // PATCH)
        self.patch_embed = PatchEmbed(in_chans, cfg.embed_dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, cfg.embed_dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + self.grid[0] * self.grid[1], cfg.embed_dim))
        rates = [drop_path_rate * i / max(cfg.depth - 1, 1) for i in range(cfg.depth)]
        self.blocks = nn.ModuleList(Block(cfg.embed_dim, cfg.num_heads, cfg.mlp_ratio, r) for r in rates)
        self._init_weights()

    def _init_weights(self) -> None:
        """timm's default ("") init; the patch conv keeps PyTorch's default."""
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        for m in self.blocks.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)
            elif isinstance(m, nn.LayerNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def pos_embed_for(self, grid: tuple[int, int]) -> Tensor:
        return resample_pos_embed(self.pos_embed, self.grid, grid)

    def forward_tokens(self, x: Tensor, hooks: Sequence[int]) -> tuple[list[Tensor], tuple[int, int]]:
        """Outputs of blocks `hooks` (0-based), each B×(1+h·w)×D, and the token grid (h, w)."""
        h, w = x.shape[-2:]
        if h % PATCH or w % PATCH:
            raise LusegError(f"ViT: input size {h}x{w} is not divisible by the patch size {PATCH}")
        if max(hooks) >= len(self.blocks) or min(hooks) < 0:
            raise LusegError(f"ViT: hooks {list(hooks)} outside 0..{len(self.blocks) - 1}")
        grid = (h // PATCH, w // PATCH)
        tokens = self.patch_embed(x)
        tokens = torch.cat([self.cls_token.expand(tokens.shape[0], -1, -1), tokens], dim=1)
        tokens = tokens + self.pos_embed_for(grid)
        wanted, out = set(hooks), {}
        for i, block in enumerate(self.blocks[: max(hooks) + 1]):
            tokens = block(tokens)
            if i in wanted:
                out[i] = tokens
        return [out[i] for i in hooks], grid


def timm_filter(state: dict[str, Tensor], model: nn.Module) -> dict[str, Tensor]:
    """A timm ViT file in this model's layout: the final `norm.*` and the classifier `head.*` dropped, the
    first blocks kept for a model built with fewer (`depth=`), the position embedding resampled to the
    model's grid."""
    depth = len(model.blocks)
    state = {
        k: v
        for k, v in state.items()
        if not k.startswith(("norm.", "head."))
        and not (k.startswith("blocks.") and int(k.split(".")[1]) >= depth)
    }
    pos = state.get("pos_embed")
    if (
        pos is not None
        and pos.ndim == 3
        and pos.shape != model.pos_embed.shape
        and pos.shape[2] == model.embed_dim
    ):
        side = math.isqrt(pos.shape[1] - 1)
        if side * side + 1 != pos.shape[1]:
            raise WeightsMismatch(f"position embedding of shape {tuple(pos.shape)} is not a square grid")
        state["pos_embed"] = resample_pos_embed(pos, (side, side), model.grid)
    return state


def load_vit_weights(model: VisionTransformer, path: str | Path) -> None:
    """Load a timm-format ViT state_dict (`timm_filter`), exactly."""
    load_weights(model, path, file="pretrained ViT weights", target="the ViT variant", filter_fn=timm_filter)


def build_vit(
    variant: str = "base",
    in_chans: int = 3,
    img_size: int | Sequence[int] = 384,
    pretrained: str | Path | None = None,
    depth: int | None = None,
    drop_path_rate: float = 0.0,
) -> VisionTransformer:
    """A ViT by name (tiny/small/base/large); `depth` < the variant's keeps only the first blocks (CPU runs)."""
    key = str(variant).lower().removeprefix("vit_")
    if key not in VIT_VARIANTS:
        raise LusegError(f"unknown ViT variant {variant!r} (known: {', '.join(VIT_VARIANTS)})")
    cfg = VIT_VARIANTS[key]
    if depth is not None:
        if not 1 <= int(depth) <= cfg.depth:
            raise LusegError(f"ViT-{key}: depth {depth} outside 1..{cfg.depth}")
        cfg = VitConfig(cfg.embed_dim, int(depth), cfg.num_heads, cfg.mlp_ratio)
    model = VisionTransformer(cfg, in_chans=in_chans, img_size=img_size, drop_path_rate=drop_path_rate)
    if pretrained:
        load_vit_weights(model, pretrained)
    return model
