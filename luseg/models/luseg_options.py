"""The options of the LuSeg networks (`luseg_rgb`, `luseg_depth`, `luseg`, `luseg_gated`): each key of
their `model:` sections, its type and its default, declared once; the defaults are the reference's.

Project switches beside the reference structure:
  stem_skip_width: width of the stem skip conv and of the last decoder stage (reference 128 at every
      depth, also for null; a ResNet-18 encoder's layer1 is only 64 wide, so the cpu recipes scale it to
      32, which halves a training step there);
  encoder_width: every ResNet width × this (1.0 = the standard ResNet; the cpu recipes use 0.5, so a
      ResNet-18 step costs about a third; no pretrained file then);
  head_bias: a bias on the classifier's transposed conv (the reference has none, and without its
      BN+ReLU the head cannot learn class priors);
  upsample_init: `default` (PyTorch) or `icnr` for every 2×2 stride-2 transposed conv;
  lovasz_weight, ce_weight, class_weights: the segmentation loss, lovasz_weight · Lovász +
      ce_weight · CE(class_weights) (reference: Lovász alone, 1 and 0).
Stage II adds the CDFM term: contrastive_weight (λ; 0 = the "RGB+depth without CDFM" ablation row),
temperature (τ), contrast_source (`depth` = the paper, `rgb` = what the reference code computes),
stage2_rgb_init (`imagenet` = reference, `stage1` = copy the Stage I encoder) and teacher_checkpoint
(the Stage I run's weights file, passed by the trainer).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

from luseg import IGNORE_INDEX, NUM_CLASSES
from luseg.errors import LusegError
from luseg.models.options import RESNET_DEPTHS, option

STEM_SKIP_WIDTH = 128  # the stem skip conv 64→128 and the width after up-block 2 (as the reference)


@dataclass(frozen=True)
class LusegRGBOptions:
    """Stage I and the depth-only network: one encoder, the concatenated-skip decoder, Lovász loss."""

    encoder_depth: int = option(152, choices=RESNET_DEPTHS)
    num_classes: int = option(NUM_CLASSES, lo=1)
    pretrained: str | None = None  # local torchvision ResNet state_dict file; None = random
    logits_bn_relu: bool = True  # reference quirk: BN+ReLU on the logits
    lovasz_classes: Any = "present"  # "present", "all" or a list of class ids
    lovasz_per_image: bool = False
    ignore_index: int = IGNORE_INDEX
    stem_skip_width: int | None = option(STEM_SKIP_WIDTH, lo=4)
    encoder_width: float = option(1.0, lo=0, hi=1, lo_open=True)
    head_bias: bool = False
    upsample_init: Literal["default", "icnr"] = "default"
    lovasz_weight: float = option(1.0, lo=0)
    ce_weight: float = option(0.0, lo=0)
    class_weights: Any = None  # one weight per class, or None


@dataclass(frozen=True)
class LusegOptions(LusegRGBOptions):
    """Stage II (the final LuSeg): both encoders plus the CDFM loss term."""

    contrast_source: str = "depth"  # depth | rgb (checked by `checked`, with the paper's wording)
    contrastive_weight: float = option(1.0, lo=0)
    temperature: float = option(0.5, lo=0, lo_open=True)
    stage2_rgb_init: str = "imagenet"  # imagenet | stage1
    teacher_checkpoint: str | None = None


def checked(model: str, o: LusegRGBOptions) -> LusegRGBOptions:
    """`o` with null switches at their reference value and class weights as floats; raises on a bad value."""
    if o.stem_skip_width is None:  # null in a config: the reference width
        o = replace(o, stem_skip_width=STEM_SKIP_WIDTH)
    if o.upsample_init not in ("default", "icnr"):
        raise LusegError(f"{model}: upsample_init must be 'default' or 'icnr', got {o.upsample_init!r}")
    if o.class_weights is not None:
        if len(o.class_weights) != o.num_classes:
            raise LusegError(f"{model}: class_weights needs {o.num_classes} values, got {o.class_weights}")
        o = replace(o, class_weights=tuple(float(w) for w in o.class_weights))
    if o.lovasz_weight < 0 or o.ce_weight < 0 or o.lovasz_weight + o.ce_weight == 0:
        raise LusegError(f"{model}: need lovasz_weight, ce_weight >= 0, not both 0")
    if isinstance(o, LusegOptions):
        _check_stage2(o)
    return o


def _check_stage2(o: LusegOptions) -> None:
    if o.contrast_source not in ("depth", "rgb"):
        raise LusegError(
            f"luseg: contrast_source must be 'depth' (paper) or 'rgb' (reference code), got {o.contrast_source!r}"
        )
    if o.stage2_rgb_init not in ("imagenet", "stage1"):
        raise LusegError(f"luseg: stage2_rgb_init must be 'imagenet' or 'stage1', got {o.stage2_rgb_init!r}")
    if o.contrastive_weight < 0 or o.temperature <= 0:
        raise LusegError(
            f"luseg: need contrastive_weight >= 0 and temperature > 0, got {o.contrastive_weight}, {o.temperature}"
        )
