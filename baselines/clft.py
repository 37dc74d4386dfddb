"""CLFT, Camera-LiDAR Fusion Transformer (Gu et al., IEEE T-IV 2024) as a registered model `clft`.

Data flow, *CLFT-as-described*: one shared ViT (`luseg.nn.vit`, patch 16) runs on a 2B
batch of the RGB image and a 3-channel depth image → four hooked token maps per modality (blocks 2/5/8/11
for 12-block ViTs, 5/11/17/23 for ViT-L) → per modality and stage a Reassemble (Read: patch tokens ‖ cls →
Linear 2D→D → GELU; reshape to the h×w grid; conv1×1 D→256; resample ×4 (ConvT 4/4), ×2 (ConvT 2/2), ×1,
×½ (conv 2/2)) → four Fusion blocks, deepest first: S = RCU_rgb(R) + RCU_xyz(X) + previous; RCU_2(S);
bilinear ×2 (align_corners True) → head conv3×3 256→128, bilinear ×2, conv3×3 128→32, ReLU, conv1×1 32→K.
Loss: class-weighted cross-entropy (weighted mean over pixels), ignore_index 255.

Depth as 3 channels (`depth_input`):
- `replicate`: the dataset's normalised depth copied into 3 channels;
- `xyz`: X = (u − cx)·d/fx, Y = (v − cy)·d/fy, Z = d per pixel (CLFT's lateral / vertical / depth order,
  camera-style right/down signs), intrinsics `fx, fy, cx, cy` given for an image of `intrinsics_size`
  (default: the LunarSeg LESS camera fx = fy = 320, cx = 320, cy = 240 at 480×640) and
  scaled to the input size. XYZ is only geometric with metric depth: use it with `data.depth_mode: metric`
  (d = metres / max_range_m, so XYZ is in units of max_range_m). With `max` the normalised depth is used
  as z, each image at its own unknown scale.
Each channel is then standardised with `depth_mean` / `depth_std` (train-set statistics over
valid pixels; defaults in DEPTH_NORMS, the xyz ones measured on LunarSeg-sim) and pixels without depth
(d ≤ 0) are set to 0 after standardisation (CLFT's convention). RGB is standardised with 0.5 / 0.5 (`rgb_norm: half`, matching the augreg ViT weights) or
ImageNet mean/std (`imagenet`); never CLFT's std = mean.

What the public code (Claud1234/CLFT) does differently:
- it encodes ONLY the LiDAR tensor: the RGB image is accepted and never used, and the "RGB" and "XYZ"
  decoder branches both read the same LiDAR tokens (GitHub issue #3). `as_coded: true` reproduces that
  (the ViT runs on the depth tensor only); the default follows the paper;
- RGB is normalised with std = mean, LiDAR divided by its mean (one negative); not reproduced;
- fixed 384×384 input, no position-embedding interpolation, 24×24 grid hard-coded; here the embedding is
  resampled to any H, W divisible by 16. When H/16 or W/16 is odd the ×2 upsamplings cannot land on the
  next grid, so each fusion block upsamples to the next (shallower) map's size and the head to the input
  size — identical to CLFT's fixed ×2 whenever H, W are multiples of 32;
- the full timm forward runs (final norm, 1000-class head) and its logits are discarded; here those
  never-trained parameters are not built;
- 4 logits on Waymo (one for "ignore", weight 0); here K = 3 and ignore_index 255;
- LiDAR projections are sparse and 3×3 max-dilated; dense depth is used as is (no dilation);
- the in-place ReLU quirk of the RCU is kept: RCU(x) = conv2(ReLU(conv1(ReLU(x)))) + ReLU(x).
Non-paper sizes for CPU/CI: `variant: tiny`, `vit_depth` < 12 (first blocks only, hooks at quarters),
`resample_dim` R < 256 (the head's 128/32 channels become R/2 and R/8).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from luseg import IGNORE_INDEX, NUM_CLASSES
from luseg.errors import LusegError
from luseg.losses import segmentation_loss
from luseg.models.options import make_options, option
from luseg.models.registry import register_model
from luseg.nn.vit import PATCH, VisionTransformer, build_vit, default_hooks
from luseg.nn.weights import ReferenceCheckpoint, Rename

SCALES = (4, 8, 16, 32)  # Reassemble stage factors, shallowest first (config `reassembles`)
RGB_NORMS = {"half": ((0.5,) * 3, (0.5,) * 3), "imagenet": ((0.485, 0.456, 0.406), (0.229, 0.224, 0.225))}
# Per-channel (mean, std) defaults. replicate: a depth in [0, 1] → [-1, 1]. xyz: train-set statistics over
# valid pixels of LunarSeg-sim in `metric` mode (max_range_m 65.535; 24 frames of all four scene families):
# the vertical channel (camera 1.5 m above the ground) varies ~7× less than the others, so one shared
# std would bury the height cue that separates craters from rocks. Override for another dataset.
DEPTH_NORMS = {"replicate": ((0.5,) * 3, (0.5,) * 3), "xyz": ((0.0, 0.026, 0.18), (0.19, 0.038, 0.27))}
MODES = ("fusion", "rgb", "depth")


def depth_to_xyz(depth: Tensor, fx: float, fy: float, cx: float, cy: float) -> Tensor:
    """[B,1,H,W] z-depth → [B,3,H,W] camera-frame (X right, Y down, Z forward); 0 where depth is 0."""
    _, _, h, w = depth.shape
    u = torch.arange(w, device=depth.device, dtype=depth.dtype).view(1, 1, 1, w)
    v = torch.arange(h, device=depth.device, dtype=depth.dtype).view(1, 1, h, 1)
    return torch.cat([(u - cx) * depth / fx, (v - cy) * depth / fy, depth], dim=1)


def scale_intrinsics(
    fx: float, fy: float, cx: float, cy: float, native: Sequence[int], size: Sequence[int]
) -> tuple[float, float, float, float]:
    """Intrinsics of an image of `native` (H, W) resized to `size` (pixel-centre convention)."""
    sy, sx = size[0] / native[0], size[1] / native[1]
    return fx * sx, fy * sy, (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5


class Read(nn.Module):
    """Read "projection": each patch token concatenated with the cls token → Linear 2D→D → GELU."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.project = nn.Sequential(nn.Linear(2 * dim, dim), nn.GELU())

    def forward(self, tokens: Tensor) -> Tensor:
        cls, patches = tokens[:, :1], tokens[:, 1:]
        return self.project(torch.cat([patches, cls.expand_as(patches)], dim=-1))


class Resample(nn.Module):
    """conv1×1 D→R at the token grid, then the stage's resampling."""

    def __init__(self, dim: int, out: int, scale: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(dim, out, 1)
        if scale == 4:
            self.conv2 = nn.ConvTranspose2d(out, out, 4, 4)
        elif scale == 8:
            self.conv2 = nn.ConvTranspose2d(out, out, 2, 2)
        elif scale == 32:
            self.conv2 = nn.Conv2d(out, out, 2, 2)
        elif scale != 16:
            raise LusegError(f"clft: reassemble scale {scale} not in {SCALES}")

    def forward(self, x: Tensor) -> Tensor:
        x = self.conv1(x)
        return self.conv2(x) if hasattr(self, "conv2") else x


class Reassemble(nn.Module):
    def __init__(self, dim: int, out: int, scale: int) -> None:
        super().__init__()
        self.read = Read(dim)
        self.resample = Resample(dim, out, scale)

    def forward(self, tokens: Tensor, grid: tuple[int, int]) -> Tensor:
        x = self.read(tokens)  # B × h·w × D, row-major
        return self.resample(x.transpose(1, 2).reshape(x.shape[0], -1, grid[0], grid[1]))


class ResidualConvUnit(nn.Module):
    """ReLU, conv3×3, ReLU, conv3×3, + ReLU(x) (the reference's in-place first ReLU)."""

    def __init__(self, ch: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.conv2 = nn.Conv2d(ch, ch, 3, padding=1)

    def forward(self, x: Tensor) -> Tensor:
        x = F.relu(x)
        return self.conv2(F.relu(self.conv1(x))) + x


class Fusion(nn.Module):
    """S = RCU_rgb(R) + RCU_xyz(X) + P; RCU_2(S); bilinear up (align_corners True) to `size`."""

    def __init__(self, ch: int) -> None:
        super().__init__()
        self.res_conv_rgb = ResidualConvUnit(ch)
        self.res_conv_xyz = ResidualConvUnit(ch)
        self.res_conv2 = ResidualConvUnit(ch)

    def forward(
        self, rgb: Tensor | None, xyz: Tensor | None, prev: Tensor | None, size: Sequence[int]
    ) -> Tensor:
        # A single-modality mode's missing term is exactly 0 and its RCU is not run.
        terms = [self.res_conv_rgb(rgb)] if rgb is not None else []
        terms += [self.res_conv_xyz(xyz)] if xyz is not None else []
        terms += [prev] if prev is not None else []
        s = terms[0]
        for t in terms[1:]:
            s = s + t
        return F.interpolate(self.res_conv2(s), size=tuple(size), mode="bilinear", align_corners=True)


class HeadSeg(nn.Module):
    """conv3×3 R→R/2 → bilinear up to the input → conv3×3 R/2→R/8 → ReLU → conv1×1 R/8→K.

    At the reference R = 256 these are CLFT's fixed 128 and 32 channels; a smaller (non-paper) R scales
    them with it, so the full-resolution convs of CPU/CI variants stay cheap.
    """

    def __init__(self, ch: int, num_classes: int) -> None:
        super().__init__()
        mid, last = max(ch // 2, 1), max(ch // 8, 1)
        # Index layout of CLFT's nn.Sequential (head.0/2/4); slot 1 is its ×2 upsampling, done in forward.
        self.head = nn.Sequential(
            nn.Conv2d(ch, mid, 3, padding=1), nn.Identity(), nn.Conv2d(mid, last, 3, padding=1), nn.ReLU(),
            nn.Conv2d(last, num_classes, 1),
        )  # fmt: skip

    def forward(self, x: Tensor, size: Sequence[int]) -> Tensor:
        x = F.interpolate(self.head[0](x), size=tuple(size), mode="bilinear", align_corners=True)
        return self.head[4](self.head[3](self.head[2](x)))


# The authors' released state_dict (`luseg import-weights`): the timm ViT under `transformer_encoders.`, the
# decoder under CLFT's own module names. The reference runs timm's final norm and 1000-class head and
# discards their output, so they are skipped; its ViT saw only the LiDAR tensor, hence `as_coded`.
REFERENCE = ReferenceCheckpoint(
    "Claud1234/CLFT clft/clft.py CLFT (model_state_dict)",
    renames=(Rename("vit.", "transformer_encoders.", "the timm ViT backbone (timm key names below it)"),),
    unused=("transformer_encoders.norm.", "transformer_encoders.head."),
    unused_why="timm's final LayerNorm and 1000-class head: run by the reference, output discarded",
    shape_keys=("variant", "vit_depth", "resample_dim", "img_size"),
    defaults={"model": {"as_coded": True}},
)


@dataclass(frozen=True)
class CLFTOptions:
    """The `model:` keys of CLFT, their types and defaults (the reference's), declared once."""

    variant: str = "base"
    num_classes: int = option(NUM_CLASSES, lo=1)
    class_weights: Sequence[float] | None = (1.0, 4.0, 10.0)
    depth_input: str = "replicate"
    fx: float = 320.0
    fy: float = 320.0
    cx: float = 320.0
    cy: float = 240.0
    intrinsics_size: Sequence[int] = (480, 640)
    depth_mean: Sequence[float] | None = None
    depth_std: Sequence[float] | None = None
    rgb_norm: str = "half"
    mode: str = "fusion"
    as_coded: bool = False
    vit_depth: int | None = None
    hooks: Sequence[int] | None = None
    resample_dim: int = 256
    img_size: int | Sequence[int] = 384
    pretrained: str | None = None
    lovasz_weight: float = option(0.0, lo=0)


@register_model("clft", label="CLFT", order=20, reference=REFERENCE, options=CLFTOptions)
class CLFT(nn.Module):
    """CLFT-{tiny,small,base,large}; the paper's CLFT-Base is `variant: base`."""

    def __init__(self, **values: Any) -> None:
        super().__init__()
        o = make_options(CLFTOptions, "clft", values)
        self.lovasz_weight = float(o.lovasz_weight)  # project switch: + Lovász on the logits
        if o.depth_input not in DEPTH_NORMS:
            raise LusegError(f"clft: depth_input must be one of {list(DEPTH_NORMS)} (got {o.depth_input!r})")
        if o.rgb_norm not in RGB_NORMS:
            raise LusegError(f"clft: rgb_norm must be one of {list(RGB_NORMS)} (got {o.rgb_norm!r})")
        if o.mode not in MODES:
            raise LusegError(f"clft: mode must be one of {list(MODES)} (got {o.mode!r})")
        if o.class_weights is not None and len(o.class_weights) != o.num_classes:
            raise LusegError(
                f"clft: class_weights needs {o.num_classes} entries (got {list(o.class_weights)})"
            )
        self.vit: VisionTransformer = build_vit(
            o.variant, img_size=o.img_size, pretrained=o.pretrained, depth=o.vit_depth
        )
        self.hooks = (
            tuple(int(h) for h in o.hooks) if o.hooks is not None else default_hooks(len(self.vit.blocks))
        )
        if len(self.hooks) != 4:
            raise LusegError(f"clft: hooks needs 4 block indices (got {list(self.hooks)})")
        d = self.vit.embed_dim
        self.reassembles_RGB = nn.ModuleList(Reassemble(d, o.resample_dim, s) for s in SCALES)
        self.reassembles_XYZ = nn.ModuleList(Reassemble(d, o.resample_dim, s) for s in SCALES)
        self.fusions = nn.ModuleList(Fusion(o.resample_dim) for _ in SCALES)
        self.head_segmentation = HeadSeg(o.resample_dim, o.num_classes)
        self.depth_input, self.mode, self.as_coded = o.depth_input, o.mode, bool(o.as_coded)
        self.intrinsics = (float(o.fx), float(o.fy), float(o.cx), float(o.cy))
        self.intrinsics_size = tuple(int(x) for x in o.intrinsics_size)
        mean, std = RGB_NORMS[o.rgb_norm]
        dmean, dstd = DEPTH_NORMS[o.depth_input]
        self._buffer("rgb_mean", mean)
        self._buffer("rgb_std", std)
        self._buffer("depth_mean", dmean if o.depth_mean is None else o.depth_mean)
        self._buffer("depth_std", dstd if o.depth_std is None else o.depth_std)
        weights = torch.tensor([float(w) for w in o.class_weights]) if o.class_weights is not None else None
        self.register_buffer("class_weights", weights, persistent=False)

    def _buffer(self, name: str, values: Sequence[float]) -> None:
        if len(values) != 3:
            raise LusegError(f"clft: {name} needs 3 entries (got {list(values)})")
        self.register_buffer(
            name, torch.tensor([float(v) for v in values]).view(1, 3, 1, 1), persistent=False
        )

    def depth_image(self, depth: Tensor) -> Tensor:
        """The 3-channel, standardised depth input of the ViT (replicated or XYZ), 0 where depth is missing."""
        if self.depth_input == "xyz":
            k = scale_intrinsics(*self.intrinsics, self.intrinsics_size, depth.shape[-2:])
            x = depth_to_xyz(depth, *k)
        else:
            x = depth.expand(-1, 3, -1, -1)
        return ((x - self.depth_mean) / self.depth_std) * (depth > 0).to(x.dtype)

    def encode(self, rgb: Tensor, depth3: Tensor) -> tuple[list[Tensor] | None, list[Tensor] | None, tuple]:
        """Hooked tokens for the RGB and depth branches (None where the mode drops a branch)."""
        if self.as_coded:  # public code: only the depth/LiDAR tensor is encoded, both branches read it
            tokens, grid = self.vit.forward_tokens(depth3, self.hooks)
            return (tokens if self.mode != "depth" else None), (tokens if self.mode != "rgb" else None), grid
        if self.mode == "rgb":
            tokens, grid = self.vit.forward_tokens(rgb, self.hooks)
            return tokens, None, grid
        if self.mode == "depth":
            tokens, grid = self.vit.forward_tokens(depth3, self.hooks)
            return None, tokens, grid
        tokens, grid = self.vit.forward_tokens(torch.cat([rgb, depth3], dim=0), self.hooks)
        b = rgb.shape[0]
        return [t[:b] for t in tokens], [t[b:] for t in tokens], grid

    def intermediates(self, batch: Mapping[str, Tensor]) -> dict[str, list[Tensor | None] | Tensor]:
        """Every stage of the forward pass: hooked tokens, reassembled maps, fusion outputs, logits."""
        rgb, depth = batch["rgb"], batch["depth"]
        h, w = rgb.shape[-2:]
        if h % PATCH or w % PATCH:
            raise LusegError(f"clft: input size {h}x{w} must be divisible by {PATCH}")
        rgb = (rgb - self.rgb_mean) / self.rgb_std
        t_rgb, t_xyz, grid = self.encode(rgb, self.depth_image(depth))
        r = [m(t, grid) for m, t in zip(self.reassembles_RGB, t_rgb)] if t_rgb is not None else [None] * 4
        x = [m(t, grid) for m, t in zip(self.reassembles_XYZ, t_xyz)] if t_xyz is not None else [None] * 4
        maps = r if t_rgb is not None else x
        fusions: list[Tensor | None] = [None] * 4
        prev = None
        for i in (3, 2, 1, 0):  # deepest first; each block ends on the next shallower grid (×2)
            size = maps[i - 1].shape[-2:] if i > 0 else (2 * maps[0].shape[-2], 2 * maps[0].shape[-1])
            prev = fusions[i] = self.fusions[i](r[i], x[i], prev, size)
        logits = self.head_segmentation(prev, (h, w))
        return {"tokens_rgb": t_rgb, "tokens_xyz": t_xyz, "reassemble_rgb": r, "reassemble_xyz": x,
                "fusion": fusions, "logits": logits}  # fmt: skip

    def forward(self, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        return {"logits": self.intermediates(batch)["logits"]}

    def loss(self, outputs: Mapping[str, Tensor], batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        terms = segmentation_loss(
            outputs["logits"], batch["label"], lovasz_weight=self.lovasz_weight, ce_weight=1.0,
            class_weights=None if self.class_weights is None else self.class_weights.tolist(),
            ignore_index=IGNORE_INDEX,
        )  # fmt: skip
        return {"total": terms.pop("seg"), **terms}
