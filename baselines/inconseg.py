"""InconSeg (lab-sun/InconSeg, RA-L 2023) registered as `inconseg`.

Two ResNet encoders (RGB; depth with a 1-channel stem = channel mean of the RGB stem), two five-stage
decoders of InconSeg up-blocks with additive skips, and depth→RGB fusion in the decoder: plain addition
after stages 5 and 4 (1/16, 1/8; reference FusionV1) and Residual-Guided Fusion (RGF, reference
FusionV10) after stages 3, 2 and 1 (1/4, 1/2, full resolution).

Outputs (the reference's eight tensors in order): `logits_depth` (depth decoder),
`logits` (the final RGF_1 fused map — the one the reference evaluates), `pre1`, `res1` (full
resolution), `pre2`, `res2` (1/2), `pre3`, `res3` (1/4). Loss (as the reference): CE(depth) + CE(final) +
Σₙ [CE(preₙ, yₙ) + CE(resₙ, mₙ)], all weights 1, yₙ the nearest-downsampled label (top-left pixel of
each cell) and mₙ = `residual_target(preₙ, yₙ)`.

Faithful points: encoder taps (stem before max-pool, layer1–4) and the ResNet-152 widths; up-block
structure (shared `luseg.nn.blocks.UpBlock` = upbolckV1); additive skips with the stem skip through a
conv3×3 64→128; the depth stream never sees RGB; RGF exactly as specified (diff = depth − rgb, 1×1
pre-segmentation and complement convs, residual 3×3 with identity, 1×1 feedback, 1×1 fusion over
[r, r⊙fb, fb]; identities when C = K; no BN or activation inside); the loss terms and their weights;
the residual target from the detached argmax; the non-negative per-branch logits (BN+ReLU'd last
up-block). Per-module counts at ResNet-152 / K = 3 match the reference's (tests/test_inconseg.py).

Deviations:
- ignore index 255 in every CE term (the reference has none); since argmax ∈ {0..K−1} never
  equals 255, the residual target keeps 255 wherever the label does;
- `logits_bn_relu=False` (a switch, default True = reference) drops the BN+ReLU of both decoders'
  last up-block;
- `encoder_depth` other than 152 uses the same rules with the encoder's widths (decoder stage k outputs
  the width of skip k; the stem skip conv is 64→128 at every depth);
- internal names of the RGF convs (`pre_conv`, `comp_conv`, `res_conv`, `feedback`, `fuse`) are
  this project's; the top-level names follow the reference lineage
  (`encoder_rgb_*`, `encoder_depth_*`, `deconv*_rgb|depth`, `skip_tranform_*`, `fusion3/2/1`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import Tensor, nn

from luseg import IGNORE_INDEX, NUM_CLASSES
from luseg.errors import LusegError
from luseg.losses import cross_entropy, segmentation_loss
from luseg.models.options import RESNET_DEPTHS, make_options, option
from luseg.models.registry import register_model
from luseg.nn.blocks import UpBlock, check_input_size, conv3x3
from luseg.nn.resnet import attach_encoder, build_resnet, encode, out_channels
from luseg.nn.weights import ReferenceCheckpoint, Rename

STEM_SKIP_WIDTH = 128
OUTPUT_NAMES = ("logits_depth", "logits", "pre1", "res1", "pre2", "res2", "pre3", "res3")


def residual_target(pre_logits: Tensor, labels: Tensor) -> Tensor:
    """RGF residual target m: the label where the branch's own argmax is wrong, 0 where
    it is right. Built from the detached logits (no gradient). Ignored pixels (255) stay 255, because an
    argmax in 0..K−1 never equals 255."""
    pred = pre_logits.detach().argmax(dim=1)
    return torch.where(pred != labels, labels, torch.zeros_like(labels))


def downsample_labels(labels: Tensor, factor: int) -> Tensor:
    """PyTorch "nearest" downsampling by an integer factor: the top-left pixel of each cell (as the reference)."""
    return labels[:, ::factor, ::factor]


class ResidualGuidedFusion(nn.Module):
    """Reference FusionV10 on C channels for K classes; returns (pre, res, fused)."""

    def __init__(self, channels: int, num_classes: int) -> None:
        super().__init__()
        self.project = channels != num_classes
        if self.project:
            self.pre_conv = nn.Conv2d(channels, num_classes, 1)  # RGB pre-segmentation
            self.comp_conv = nn.Conv2d(channels, num_classes, 1)  # complement of (depth − rgb)
            self.feedback = nn.Conv2d(num_classes, channels, 1)  # residual back to feature space
        self.res_conv = nn.Conv2d(num_classes, num_classes, 3, padding=1)
        self.fuse = nn.Conv2d(3 * channels, channels, 1)

    def forward(self, rgb: Tensor, depth: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        diff = depth - rgb
        if self.project:
            pre, s = self.pre_conv(rgb), self.comp_conv(diff)
        else:
            pre, s = rgb, diff
        res = s + self.res_conv(s)
        fb = self.feedback(res) if self.project else res
        fused = self.fuse(torch.cat([rgb, rgb * fb, fb], dim=1))
        return pre, res, fused


def _reference_renames() -> tuple[Rename, ...]:
    """RGF (reference FusionV10): our descriptive conv names vs the reference's; the rest maps to itself."""
    out = []
    for n in (3, 2):  # C ≠ K: the two C→K convs exist only here (identities in fusion1)
        out += [
            Rename(f"fusion{n}.pre_conv.", f"fusion{n}.rgbsegconv.", "RGB pre-segmentation, conv1×1 C→K of r"),
            Rename(f"fusion{n}.comp_conv.", f"fusion{n}.depthsegconv.", "conv1×1 C→K of the difference d − r"),
        ]  # fmt: skip
    for n in (3, 2, 1):
        out += [
            Rename(f"fusion{n}.res_conv.", f"fusion{n}.feature_conv1.", "residual conv3×3 K→K (res = s + conv(s))"),
            Rename(f"fusion{n}.fuse.", f"fusion{n}.fusion_conv.", "conv1×1 3C→C over [r, r⊙fb, fb]"),
        ]  # fmt: skip
    return tuple(out)


# The authors' released state_dict (`luseg import-weights`).
REFERENCE = ReferenceCheckpoint(
    "lab-sun/InconSeg model/InconSeg.py InconSeg",
    renames=_reference_renames(),
    shape_keys=("encoder_depth", "logits_bn_relu"),
)


@dataclass(frozen=True)
class InconSegOptions:
    """The `model:` keys of InconSeg, their types and defaults (the reference's), declared once."""

    encoder_depth: int = option(152, choices=RESNET_DEPTHS)
    num_classes: int = option(NUM_CLASSES, lo=1)
    pretrained: str | None = None
    logits_bn_relu: bool = True
    ignore_index: int = IGNORE_INDEX
    stem_skip_width: int | None = option(None, lo=4)
    encoder_width: float = option(1.0, lo=0, hi=1, lo_open=True)
    upsample_init: Literal["default", "icnr"] = "default"
    lovasz_weight: float = option(0.0, lo=0)
    class_weights: list[float] | None = None


@register_model("inconseg", label="InconSeg", order=30, reference=REFERENCE, options=InconSegOptions)
class InconSeg(nn.Module):
    """Two encoders, two decoders, depth→RGB fusion in the decoder."""

    def __init__(self, **values: Any) -> None:
        super().__init__()
        o = make_options(InconSegOptions, "inconseg", values)
        # Project switches (defaults = reference): the stem skip / stage-2 width (128 at every
        # depth in the reference), a ResNet width multiplier (encoder_width < 1: no pretrained file), ICNR init of the stride-2 transposed convs, and a Lovász term and class
        # weights on the final map's CE (the reference's plain CE lets rare rocks vanish).
        stem = o.stem_skip_width or STEM_SKIP_WIDTH
        if o.upsample_init not in ("default", "icnr"):
            raise LusegError(f"inconseg: upsample_init must be 'default' or 'icnr', got {o.upsample_init!r}")
        if o.class_weights is not None and len(o.class_weights) != o.num_classes:
            raise LusegError(f"inconseg: class_weights needs {o.num_classes} values, got {o.class_weights}")
        self.lovasz_weight = float(o.lovasz_weight)
        self.class_weights = None if o.class_weights is None else [float(w) for w in o.class_weights]
        self.encoder_depth = o.encoder_depth
        self.num_classes = o.num_classes
        self.ignore_index = o.ignore_index
        self.pretrained_from: dict[str, str | None] = {}
        c = out_channels(o.encoder_depth, o.encoder_width)
        ins = (c[4], c[3], c[2], c[1], stem)
        outs = (c[3], c[2], c[1], stem, o.num_classes)
        for mod in ("depth", "rgb"):  # the reference runs the depth stream first
            resnet = build_resnet(o.encoder_depth, 3 if mod == "rgb" else 1, o.pretrained, o.encoder_width)
            attach_encoder(self, f"encoder_{mod}", resnet)
            self.pretrained_from[f"encoder_{mod}"] = resnet.pretrained_from
            self.add_module(f"skip_tranform_{mod}", conv3x3(c[0], stem))
            for stage, cin, cout in zip((5, 4, 3, 2, 1), ins, outs):
                block = UpBlock(cin, cout, o.logits_bn_relu or stage != 1, icnr=o.upsample_init == "icnr")
                self.add_module(f"deconv{stage}_{mod}", block)
        self.fusion3 = ResidualGuidedFusion(c[1], o.num_classes)
        self.fusion2 = ResidualGuidedFusion(stem, o.num_classes)
        self.fusion1 = ResidualGuidedFusion(o.num_classes, o.num_classes)

    def _decoder_stage(self, mod: str, stage: int, x: Tensor, taps: list[Tensor]) -> Tensor:
        """Up-block `stage` of modality `mod` plus its additive skip (none after stage 1)."""
        x = getattr(self, f"deconv{stage}_{mod}")(x)
        if stage == 2:
            return x + getattr(self, f"skip_tranform_{mod}")(taps[0])
        return x + taps[stage - 2] if stage > 2 else x

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        rgb, depth = batch["rgb"], batch["depth"]
        check_input_size(rgb, "inconseg")
        dt = encode(self, "encoder_depth", depth)
        d = {5: self._decoder_stage("depth", 5, dt[4], dt)}
        for stage in (4, 3, 2, 1):
            d[stage] = self._decoder_stage("depth", stage, d[stage + 1], dt)

        rt = encode(self, "encoder_rgb", rgb)
        r = self._decoder_stage("rgb", 5, rt[4], rt) + d[5]  # FusionV1: plain sum
        r = self._decoder_stage("rgb", 4, r, rt) + d[4]
        pre3, res3, r = self.fusion3(self._decoder_stage("rgb", 3, r, rt), d[3])
        pre2, res2, r = self.fusion2(self._decoder_stage("rgb", 2, r, rt), d[2])
        pre1, res1, out = self.fusion1(self._decoder_stage("rgb", 1, r, rt), d[1])
        values = (d[1], out, pre1, res1, pre2, res2, pre3, res3)
        return dict(zip(OUTPUT_NAMES, values))

    def loss(self, outputs: Mapping[str, Tensor], batch: Mapping[str, Any]) -> dict[str, Tensor]:
        y = batch["label"]

        def ce(logits: Tensor, target: Tensor) -> Tensor:
            return cross_entropy(logits.float(), target, ignore_index=self.ignore_index)

        final = segmentation_loss(
            outputs["logits"], y, lovasz_weight=self.lovasz_weight, ce_weight=1.0,
            class_weights=self.class_weights, ignore_index=self.ignore_index,
        )  # fmt: skip
        terms = {"ce_depth": ce(outputs["logits_depth"], y), "ce_final": final["ce"]}
        if "lovasz" in final:
            terms["lovasz_final"] = self.lovasz_weight * final["lovasz"]
        for n, factor in ((1, 1), (2, 2), (3, 4)):
            yn = downsample_labels(y, factor)
            pre = outputs[f"pre{n}"]
            terms[f"ce_pre{n}"] = ce(pre, yn)
            terms[f"ce_res{n}"] = ce(outputs[f"res{n}"], residual_target(pre, yn))
        return {"total": sum(terms.values()), **terms}
