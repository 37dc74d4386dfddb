"""PotCrackSeg (lab-sun/PotCrackSeg, IEEE T-IV 2024) as a registered model `potcrackseg`.

Data flow: two independent SegFormer MiT encoders (`luseg.nn.mit`; RGB, and depth
replicated to 3 channels) → per modality an All-MLP head (per-stage Linear C_i→E, upsample to 1/4,
concat [4,3,2,1], conv1×1 4E→E + BN + ReLU + Dropout2d(0.1), conv1×1 E→K = P_X; E = 512) → fusion trunk
(per-stage sums rgb_i + depth_i of the upsampled embeddings, concat, conv1×1 4E→E + BN + ReLU = F) →
dual complementary module DRC (per modality M_X = conv1×1 E→K (F); Comp_X = M_X + ReLU(BN(conv3×3 M_X));
Fus_X = conv1×1 2K→K [P_X, Comp_X]) → Fus_rgb, Fus_depth upsampled to the input → voting conv3×3 2K→K = Final.
Loss (as the reference): 0.5 · [CE(P_rgb, y4) + CE(Comp_rgb, m_rgb) + CE(P_depth, y4) + CE(Comp_depth, m_depth)]
+ CE(Final, y), y4 the nearest-downsampled label, m_X = `complement_target(P_X, y4)`.

Faithful to the reference code:
- the fusion trunk adds per-stage embeddings and has its own fuse conv (the code, not the paper figure);
- stochastic depth 0.1 with the code's constant stage-2 rate (RGB stream rate of index `cur`, depth stream
  of `cur + 1`; `drop_path_quirk: true`), trunc-normal / normal(√(2/fan_out)) encoder init;
- head BatchNorms eps 1e-3, momentum 0.1, weight 1 / bias 0; every head Conv2d (MLP fuse and predictor
  convs, trunk, DRC) Kaiming-normal fan_in / ReLU gain with its bias at PyTorch's default; MLP Linears and
  the voting conv keep PyTorch's default init;
- RGB only /255 (the config's ImageNet normalisation is never applied: `rgb_norm: none`); depth as the
  dataset normalises it (the reference: per-image max), replicated to 3 channels inside the model;
- the CE terms on Fus_rgb↑ / Fus_depth↑ are commented out in the code and absent here; no class weights.

Deviations (adaptations to the lunar data, or named switches):
- K = 3 lunar classes and ignore_index 255 on every CE term (the reference uses none); 255 propagates
  through the nearest downsampling, so complement targets are 255 at ignored pixels;
- the two encoder streams are two `MixTransformer` modules (`encoder_rgb`, `encoder_depth`) instead of one
  module with `extra_`-prefixed copies; a `mit_bX.pth` file loads into both, as the reference's loader does;
- `rgb_norm: imagenet` (improved recipe) applies the ImageNet mean/std the reference config defines but
  never uses; `drop_path_quirk: false` gives upstream SegFormer's linear rates in stage 2;
- `backbone: tiny` and `embed_dim` < 512 are non-paper sizes for CPU/CI runs; `mit:` overrides widths etc.;
- iterations per epoch come from the real loader (the trainer's business; the reference hard-codes 1151).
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
from luseg.losses import cross_entropy, segmentation_loss
from luseg.models.options import make_options, option
from luseg.models.registry import register_model
from luseg.nn.mit import MixTransformer, build_mit, linear_drop_path_rates, mit_config
from luseg.nn.weights import ReferenceCheckpoint, Rename

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
OUTPUT_KEYS = ("p_rgb", "comp_rgb", "fus_rgb", "p_depth", "comp_depth", "fus_depth", "logits")


def complement_target(pred_logits: Tensor, label: Tensor) -> Tensor:
    """m_X of the loss: the label where the branch's own argmax is wrong, 0 (background) where it is right.

    `pred_logits` [B,K,h,w], `label` [B,h,w] at the same size. No gradient flows (argmax). Ignored pixels
    (255) never equal an argmax, so they stay 255 and drop out of the CE.
    """
    wrong = pred_logits.detach().argmax(dim=1) != label
    return torch.where(wrong, label, torch.zeros_like(label))


def downsample_label(label: Tensor, size: Sequence[int]) -> Tensor:
    """Nearest-neighbour label downsampling (as the reference's F.interpolate on the label), 255 kept."""
    if tuple(label.shape[-2:]) == tuple(size):
        return label
    return F.interpolate(label[:, None].float(), size=tuple(size), mode="nearest")[:, 0].long()


def potcrackseg_drop_path_rates(depths: Sequence[int], rate: float, stream: str) -> list[list[float]]:
    """The reference's rates: linear 0…rate, but stage 2 constant at index cur (RGB) / cur+1 (depth)."""
    flat = [r for stage in linear_drop_path_rates(depths, rate) for r in stage]
    rates = linear_drop_path_rates(depths, rate)
    cur = depths[0] + (1 if stream == "depth" else 0)
    rates[1] = [flat[min(cur, len(flat) - 1)]] * depths[1]
    return rates


def _conv_bn_relu(cin: int, cout: int, eps: float, momentum: float) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 1), nn.BatchNorm2d(cout, eps=eps, momentum=momentum), nn.ReLU())


class MLPHead(nn.Module):
    """One modality's SegFormer All-MLP head; also exposes the upsampled embeddings."""

    def __init__(
        self, dims: Sequence[int], embed_dim: int, num_classes: int, dropout: float, eps: float, mom: float
    ):
        super().__init__()
        self.linear_c = nn.ModuleList(nn.Linear(c, embed_dim) for c in dims)
        self.linear_fuse = _conv_bn_relu(4 * embed_dim, embed_dim, eps, mom)
        self.dropout = nn.Dropout2d(dropout)
        self.linear_pred = nn.Conv2d(embed_dim, num_classes, 1)

    def embed(self, feats: Sequence[Tensor]) -> list[Tensor]:
        """Per-stage E-channel maps, all at the stage-1 (1/4) size, in stage order 1..4."""
        size = feats[0].shape[-2:]
        out = []
        for f, lin in zip(feats, self.linear_c):
            b, _, h, w = f.shape
            e = lin(f.flatten(2).transpose(1, 2)).transpose(1, 2).reshape(b, -1, h, w)
            if e.shape[-2:] != size:
                # NCHW first: the token reshape yields a view with channels_last strides (and an odd batch
                # stride at B = 1) that CPU bilinear upsampling copies slowly; the concat wants NCHW anyway.
                e = F.interpolate(e.contiguous(), size=size, mode="bilinear", align_corners=False)
            out.append(e)
        return out

    def predict(self, embeds: Sequence[Tensor]) -> Tensor:
        x = self.linear_fuse(torch.cat(embeds[::-1], dim=1))  # order [4, 3, 2, 1]
        return self.linear_pred(self.dropout(x))


class ComplementBranch(nn.Module):
    """One half of DRC: M = conv1×1(F); Comp = M + ReLU(BN(conv3×3 M)); Fus = conv1×1 [P, Comp]."""

    def __init__(self, embed_dim: int, num_classes: int, eps: float, mom: float) -> None:
        super().__init__()
        k = num_classes
        self.missing = nn.Conv2d(embed_dim, k, 1)
        self.refine = nn.Sequential(
            nn.Conv2d(k, k, 3, padding=1), nn.BatchNorm2d(k, eps=eps, momentum=mom), nn.ReLU()
        )
        self.fuse = nn.Conv2d(2 * k, k, 1)

    def forward(self, trunk: Tensor, pred: Tensor) -> tuple[Tensor, Tensor]:
        m = self.missing(trunk)
        comp = m + self.refine(m)
        return comp, self.fuse(torch.cat([pred, comp], dim=1))


class DRC(nn.Module):
    """Dual semantic-feature complementary module: one ComplementBranch per modality."""

    def __init__(self, embed_dim: int, num_classes: int, eps: float, mom: float) -> None:
        super().__init__()
        self.rgb = ComplementBranch(embed_dim, num_classes, eps, mom)
        self.depth = ComplementBranch(embed_dim, num_classes, eps, mom)

    def forward(self, trunk: Tensor, p_rgb: Tensor, p_depth: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        comp_rgb, fus_rgb = self.rgb(trunk, p_rgb)
        comp_depth, fus_depth = self.depth(trunk, p_depth)
        return comp_rgb, comp_depth, fus_rgb, fus_depth


class DecoderHead(nn.Module):
    """Both MLP heads, the fusion trunk and DRC — the reference's decoder head (4,209,386 parameters at K=3)."""

    def __init__(
        self, dims: Sequence[int], embed_dim: int, num_classes: int, dropout: float, eps: float, mom: float
    ):
        super().__init__()
        self.head_rgb = MLPHead(dims, embed_dim, num_classes, dropout, eps, mom)
        self.head_depth = MLPHead(dims, embed_dim, num_classes, dropout, eps, mom)
        self.trunk = _conv_bn_relu(4 * embed_dim, embed_dim, eps, mom)
        self.drc = DRC(embed_dim, num_classes, eps, mom)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_in", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def inference_form(self) -> FusedDecoderHead:
        """The same function of the features, computed at the stages' own resolutions (`FusedDecoderHead`);
        called by `luseg.inference.fast.make_fast`, which checks the equality in float64."""
        return FusedDecoderHead(self)

    def forward(self, feats_rgb: Sequence[Tensor], feats_depth: Sequence[Tensor]) -> dict[str, Tensor]:
        e_rgb, e_depth = self.head_rgb.embed(feats_rgb), self.head_depth.embed(feats_depth)
        p_rgb, p_depth = self.head_rgb.predict(e_rgb), self.head_depth.predict(e_depth)
        sums = [a + b for a, b in zip(e_rgb, e_depth)]
        trunk = self.trunk(torch.cat(sums[::-1], dim=1))
        comp_rgb, comp_depth, fus_rgb, fus_depth = self.drc(trunk, p_rgb, p_depth)
        return {
            "p_rgb": p_rgb,
            "comp_rgb": comp_rgb,
            "fus_rgb": fus_rgb,
            "p_depth": p_depth,
            "comp_depth": comp_depth,
            "fus_depth": fus_depth,
            "trunk": trunk,
        }


def _conv_affine(block: nn.Sequential) -> tuple[Tensor, Tensor]:
    """(W [out, in], b [out]) of the 1×1 conv + BatchNorm (eval statistics) or Identity at the front of `block`."""
    conv, norm = block[0], block[1]
    w = conv.weight.detach().flatten(1)
    b = conv.bias.detach() if conv.bias is not None else w.new_zeros(w.shape[0])
    if isinstance(norm, nn.BatchNorm2d):
        scale = norm.weight.detach() * (norm.running_var + norm.eps).rsqrt()
        w, b = w * scale[:, None], (b - norm.running_mean) * scale + norm.bias.detach()
    elif not isinstance(norm, nn.Identity):
        raise LusegError(f"potcrackseg inference form: unexpected {type(norm).__name__} after a 1x1 conv")
    return w, b


def _frozen_linear(weight: Tensor, bias: Tensor | None) -> nn.Linear:
    layer = nn.Linear(
        weight.shape[1], weight.shape[0], bias=bias is not None, device=weight.device, dtype=weight.dtype
    )
    layer.weight = nn.Parameter(weight.clone(), requires_grad=False)
    if bias is not None:
        layer.bias = nn.Parameter(bias.clone(), requires_grad=False)
    return layer


class FusedDecoderHead(nn.Module):
    """`DecoderHead` rearranged for inference; the same outputs up to rounding (eval mode only).

    DecoderHead upsamples twelve 512-channel embeddings to 1/4 scale, concatenates them three times into
    2048-channel maps and runs three 1×1 convs of 2048 → 512 there (about 60 GMAC at 480x640, and most of
    PotCrackSeg's CPU time in memory traffic). Two identities move all of that to the stages' own grids:
    a 1×1 conv over a concatenation is the sum of 1×1 convs over its parts, and a per-pixel linear map
    commutes with bilinear upsampling (whose weights sum to 1, so biases pass through unchanged). So per
    stage i one Linear maps the concatenated RGB and depth tokens [f_rgb, f_depth] straight to the three
    pre-activation maps [rgb fuse, depth fuse, trunk] (3E channels, weights W_i·A_i and T_i·A_i), the three
    upsampled stage maps are summed, and one block-diagonal 1×1 conv turns ReLU of that sum into
    [P_rgb, P_depth, M_rgb, M_depth]. The DRC refinement after M_X is the original modules.
    """

    @torch.no_grad()
    def __init__(self, head: DecoderHead) -> None:
        super().__init__()
        rgb, depth, drc = head.head_rgb, head.head_depth, head.drc
        e, k = rgb.linear_pred.in_channels, rgb.linear_pred.out_channels
        (w_rgb, b_rgb), (w_depth, b_depth), (w_trunk, b_trunk) = (
            _conv_affine(m) for m in (rgb.linear_fuse, depth.linear_fuse, head.trunk)
        )
        weights, bias = [], torch.cat([b_rgb, b_depth, b_trunk])
        for i, (a_rgb, a_depth) in enumerate(zip(rgb.linear_c, depth.linear_c)):
            cols = slice((3 - i) * e, (4 - i) * e)  # stage i+1's block of the [4, 3, 2, 1] concatenation
            f_rgb, f_depth, t = w_rgb[:, cols], w_depth[:, cols], w_trunk[:, cols]
            heads = torch.block_diag(f_rgb @ a_rgb.weight, f_depth @ a_depth.weight)
            trunk = torch.cat([t @ a_rgb.weight, t @ a_depth.weight], dim=1)
            weights.append(torch.cat([heads, trunk]))  # [3E, C_rgb + C_depth]
            bias += torch.cat([f_rgb @ a_rgb.bias, f_depth @ a_depth.bias, t @ (a_rgb.bias + a_depth.bias)])
        # Every bias is constant over pixels (upsampling keeps constants), so stage 1 carries their sum.
        self.stages = nn.ModuleList(
            _frozen_linear(w, bias if i == 0 else None) for i, w in enumerate(weights)
        )
        # The 1×1 convs after the ReLU as one Linear over pixels: [3E] -> [P_rgb, P_depth, M_rgb, M_depth].
        preds = (rgb.linear_pred, depth.linear_pred, drc.rgb.missing, drc.depth.missing)
        p_rgb, p_depth, m_rgb, m_depth = (m.weight.flatten(1) for m in preds)
        w = torch.block_diag(p_rgb, p_depth, torch.cat([m_rgb, m_depth]))
        self.heads = _frozen_linear(w, torch.cat([m.bias for m in preds]))
        self.refine_rgb, self.fuse_rgb = drc.rgb.refine, drc.rgb.fuse
        self.refine_depth, self.fuse_depth = drc.depth.refine, drc.depth.fuse
        self.embed_dim, self.num_classes = e, k
        self.train(False)

    def forward(self, feats_rgb: Sequence[Tensor], feats_depth: Sequence[Tensor]) -> dict[str, Tensor]:
        if self.training:
            raise LusegError("FusedDecoderHead is an inference form: use DecoderHead to train")
        size = feats_rgb[0].shape[-2:]
        z = None
        for stage, f_rgb, f_depth in zip(self.stages, feats_rgb, feats_depth):
            # Pixels as rows [B, h, w, C_rgb + C_depth]; the result viewed back as a proper channels_last
            # map (a transpose-reshape view of tokens has odd strides at B = 1, and bilinear upsampling
            # then falls back to a slow strided copy).
            pixels = torch.cat([f_rgb.permute(0, 2, 3, 1), f_depth.permute(0, 2, 3, 1)], dim=-1)
            y = stage(pixels).permute(0, 3, 1, 2)
            if y.shape[-2:] != size:
                y = F.interpolate(y, size=size, mode="bilinear", align_corners=False)
            z = y if z is None else z.add_(y)  # in place: z is this forward's own (stage 1) output
        act = F.relu_(z)
        out = self.heads(act.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
        p_rgb, p_depth, m_rgb, m_depth = out.split(self.num_classes, dim=1)
        e = self.embed_dim
        comp_rgb, comp_depth = m_rgb + self.refine_rgb(m_rgb), m_depth + self.refine_depth(m_depth)
        return {
            "p_rgb": p_rgb,
            "comp_rgb": comp_rgb,
            "fus_rgb": self.fuse_rgb(torch.cat([p_rgb, comp_rgb], dim=1)),
            "p_depth": p_depth,
            "comp_depth": comp_depth,
            "fus_depth": self.fuse_depth(torch.cat([p_depth, comp_depth], dim=1)),
            "trunk": act[:, 2 * e :],
        }


def _reference_renames() -> tuple[Rename, ...]:
    """One dual encoder + flat head names in the reference, nested modules here."""
    out = [
        Rename("encoder_rgb.", "backbone.", "RGB MiT stream = the dual encoder's un-prefixed layers"),
        Rename("encoder_depth.patch_embed", "backbone.extra_patch_embed", "depth MiT stream = its extra_ copies"),
        Rename("encoder_depth.block", "backbone.extra_block", "depth MiT stream = its extra_ copies"),
        Rename("encoder_depth.norm", "backbone.extra_norm", "depth MiT stream = its extra_ copies"),
    ]  # fmt: skip
    for x in ("rgb", "depth"):
        head, drc = f"decode_head.head_{x}.", f"decode_head.drc.{x}."
        out += [
            Rename(f"{head}linear_c.{i}.", f"decode_head.linear_c{i + 1}_{x}.proj.", f"stage-{i + 1} Linear C→E")
            for i in range(4)
        ]  # fmt: skip
        out += [
            Rename(f"{head}linear_fuse.", f"decode_head.linear_fuse_{x}.", "conv1×1 4E→E + BN of the MLP head"),
            Rename(f"{head}linear_pred.", f"decode_head.linear_pred_{x}.", "conv1×1 E→K = P_X"),
            Rename(f"{drc}missing.", f"decode_head.DRC.{x}_segconv.", "DRC: M_X = conv1×1 E→K of the trunk"),
            Rename(f"{drc}refine.0.", f"decode_head.DRC.{x}_comple_conv1.", "DRC: conv3×3 K→K of M_X"),
            Rename(f"{drc}refine.1.", f"decode_head.DRC.{x}_comple_bn1.", "DRC: its BN"),
            Rename(f"{drc}fuse.", f"decode_head.DRC.{x}_comple_fusion_conv1.", "DRC: conv1×1 2K→K [P_X, Comp_X]"),
        ]  # fmt: skip
    out += [
        Rename("decode_head.trunk.", "decode_head.linear_fusion.", "fusion trunk conv1×1 4E→E + BN"),
        Rename("vote.", "voting.", "voting conv3×3 2K→K = the final logits"),
    ]
    return tuple(out)


# The authors' released state_dict (`luseg import-weights`); MiT's fused `kv` Linear is fused here too.
REFERENCE = ReferenceCheckpoint(
    "lab-sun/PotCrackSeg model/mysegformer/PotCrackSeg.py EncoderDecoder (dual_segformer MiT)",
    renames=_reference_renames(),
    shape_keys=("backbone", "embed_dim"),
)


@dataclass(frozen=True)
class PotCrackSegOptions:
    """The `model:` keys of PotCrackSeg, their types and defaults (the reference's), declared once."""

    backbone: str = "b2"
    num_classes: int = option(NUM_CLASSES, lo=1)
    embed_dim: int = option(512, lo=1)
    dropout: float = 0.1
    drop_path_rate: float = 0.1
    drop_path_quirk: bool = True
    pretrained: str | None = None
    aux_weight: float = 0.5
    bn_eps: float = 1e-3
    bn_momentum: float = 0.1
    rgb_norm: str = "none"
    mit: Mapping[str, Any] | None = None
    lovasz_weight: float = option(0.0, lo=0)
    class_weights: Sequence[float] | None = None


@register_model("potcrackseg", label="PotCrackSeg", order=10, reference=REFERENCE, options=PotCrackSegOptions)
class PotCrackSeg(nn.Module):
    """PotCrackSeg-XB: `backbone` b0…b5 (paper variants; train.py default b2) or the non-paper `tiny`."""

    def __init__(self, **values: Any) -> None:
        super().__init__()
        o = make_options(PotCrackSegOptions, "potcrackseg", values)
        # Project switches (defaults = reference): a Lovász term and class weights on the
        # main CE term (plain CE lets the rare rock class vanish on a short budget).
        if o.class_weights is not None and len(o.class_weights) != o.num_classes:
            raise LusegError(
                f"potcrackseg: class_weights needs {o.num_classes} values, got {o.class_weights}"
            )
        self.lovasz_weight = float(o.lovasz_weight)
        self.class_weights = None if o.class_weights is None else [float(w) for w in o.class_weights]
        if o.rgb_norm not in ("none", "imagenet"):
            raise LusegError(f"potcrackseg: rgb_norm must be 'none' or 'imagenet' (got {o.rgb_norm!r})")
        self.encoder_rgb = self._encoder(
            o.backbone, o.mit, o.drop_path_rate, o.drop_path_quirk, "rgb", o.pretrained
        )
        self.encoder_depth = self._encoder(
            o.backbone, o.mit, o.drop_path_rate, o.drop_path_quirk, "depth", o.pretrained
        )
        dims = self.encoder_rgb.embed_dims
        self.decode_head = DecoderHead(dims, o.embed_dim, o.num_classes, o.dropout, o.bn_eps, o.bn_momentum)
        self.vote = nn.Conv2d(
            2 * o.num_classes, o.num_classes, 3, padding=1
        )  # PyTorch default init (reference)
        self.aux_weight = float(o.aux_weight)
        self.rgb_norm = o.rgb_norm
        self.register_buffer("rgb_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("rgb_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @staticmethod
    def _encoder(
        backbone: str,
        mit: Mapping[str, Any] | None,
        rate: float,
        quirk: bool,
        stream: str,
        pretrained: str | None,
    ) -> MixTransformer:
        depths = mit_config(backbone, **(mit or {})).depths
        rates = potcrackseg_drop_path_rates(depths, rate, stream) if quirk else None
        return build_mit(
            backbone, drop_path_rate=rate, drop_path_rates=rates, pretrained=pretrained, **(mit or {})
        )

    def forward(self, batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        rgb, depth = batch["rgb"], batch["depth"]
        if self.rgb_norm == "imagenet":
            rgb = (rgb - self.rgb_mean) / self.rgb_std
        out = self.decode_head(self.encoder_rgb(rgb), self.encoder_depth(depth.expand(-1, 3, -1, -1)))
        size = rgb.shape[-2:]
        for key in ("fus_rgb", "fus_depth"):
            out[key] = F.interpolate(out[key], size=size, mode="bilinear", align_corners=False)
        out["logits"] = self.vote(torch.cat([out["fus_rgb"], out["fus_depth"]], dim=1))
        return out

    def loss(self, outputs: Mapping[str, Tensor], batch: Mapping[str, Tensor]) -> dict[str, Tensor]:
        """The reference loss with ignore_index 255: total = aux_weight · (four 1/4-scale terms) + CE(Final, y)."""
        label = batch["label"]
        y4 = downsample_label(label, outputs["p_rgb"].shape[-2:])
        main = segmentation_loss(
            outputs["logits"], label, lovasz_weight=self.lovasz_weight, ce_weight=1.0,
            class_weights=self.class_weights, ignore_index=IGNORE_INDEX,
        )  # fmt: skip
        terms = {"main": main["seg"]}
        for x in ("rgb", "depth"):
            p, comp = outputs[f"p_{x}"], outputs[f"comp_{x}"]
            terms[f"p_{x}"] = cross_entropy(p, y4, ignore_index=IGNORE_INDEX)
            terms[f"comp_{x}"] = cross_entropy(comp, complement_target(p, y4), ignore_index=IGNORE_INDEX)
        aux = terms["p_rgb"] + terms["comp_rgb"] + terms["p_depth"] + terms["comp_depth"]
        terms["aux"] = aux
        terms["total"] = self.aux_weight * aux + terms["main"]
        return terms
