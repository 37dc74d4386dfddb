"""The LuSeg networks: Stage I `luseg_rgb`, Stage II `luseg` (the final LuSeg), and `luseg_depth`.

- `luseg_rgb` (reference LuSeg_RGB): RGB ResNet encoder + five up-blocks; at every decoder stage the
  decoder feature and the encoder skip are concatenated → conv3×3 (bias) → BN (no ReLU); the stem skip
  (before max-pool) first passes its own conv3×3 64→128 (`skip_tranform_rgb`, sic). Loss: Lovász-Softmax.
- `luseg` (reference LuSeg_S): RGB and depth encoders, element-wise sum of the two layer4 maps, one
  decoder (`deconv*_rgb`) whose skips concatenate both modalities ([decoder, rgb, depth]). Loss:
  Lovász + λ·NT-Xent(x1, x2) with x2 = the frozen Stage I RGB layer4 and x1 = the depth layer4
  (`contrast_source='depth'`, the paper) or the Stage II RGB layer4 (`'rgb'`, what the reference code
  computes). CDFM has no parameters: it is the frozen teacher plus this loss term.
- `luseg_depth`: the depth-only network of the ablation, the Stage I structure on the depth encoder
  (1-channel stem = channel mean). The reference LuSeg_Depth class is never used and its decoder is not
  specified, so this structure (concatenated skips, names `*_depth`) is a project choice.

Faithful at ResNet-152 / 3 classes: layer for layer the reference structure, with the reference module
names (`encoder_rgb_conv1` …, `deconv5_rgb` … `deconv1_rgb`, `decoder_cat1`–`4` / `decoder_bn1`–`4` for
stages 5, 4, 3, 2, `skip_tranform_rgb` / `skip_tranform_depth`), so the used keys of the released
checkpoint map one to one. Deviations, each deliberate:
- the reference's unused modules are not built (LuSeg_S's depth decoder and RGF fusion modules,
  LuSeg_RGB's depth encoder/decoder), so the released checkpoint's unused keys (deconv*_depth, fusion*)
  are skipped by `luseg import-weights` (`LUSEG_REFERENCE`; every used key must match, strictly);
- ignore index 255 in the loss instead of the reference's −1;
- the teacher runs under no_grad and only when training with λ > 0 (the reference runs it without
  no_grad, so gradients pile up in its unused .grad buffers; its weights never change either way);
- the Stage I encoder taps only are computed for the teacher (its decoder output is never used);
- `logits_bn_relu` (default True = reference) switches off the BN+ReLU on the logits;
- `stage2_rgb_init='stage1'` copies the trained Stage I RGB encoder into the Stage II one;
- other widths than ResNet-152 keep the same rules: decoder stage k outputs the width of skip k, and
  the stem skip conv is 64→128 at every depth.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from luseg.errors import LusegError
from luseg.losses import lovasz_softmax, nt_xent, segmentation_loss
from luseg.models.luseg_options import LusegOptions, LusegRGBOptions, checked
from luseg.models.options import make_options
from luseg.models.registry import register_model
from luseg.nn.blocks import UpBlock, check_input_size, conv3x3
from luseg.nn.resnet import attach_encoder, build_resnet, encode, out_channels
from luseg.nn.weights import ReferenceCheckpoint, load_state, read_state_dict

TEACHER_MISSING = (
    "luseg Stage II needs a Stage I teacher: pass teacher_checkpoint (a luseg_rgb state_dict file)"
)

# The authors' released checkpoints (`luseg import-weights`). The module names here are the reference's,
# so every used key maps to itself; the keys of modules the reference classes build but never call are
# skipped: LuSeg_S's depth decoder and RGF fusion modules, and LuSeg_RGB's whole depth branch too.
UNUSED_REFERENCE_MODULES = (*(f"deconv{i}_depth." for i in range(1, 6)), "fusion1.", "fusion2.", "fusion3.")
_NEVER_CALLED = "built by the reference class, never called"
LUSEG_REFERENCE = ReferenceCheckpoint(
    "nubot-nudt/LuSeg model/LuSeg.py LuSeg_S (LunarSeg_final.pth)",
    unused=UNUSED_REFERENCE_MODULES,
    unused_why=f"depth decoder and RGF fusion modules: {_NEVER_CALLED}",
    shape_keys=("encoder_depth", "logits_bn_relu"),
)
LUSEG_RGB_REFERENCE = ReferenceCheckpoint(
    "nubot-nudt/LuSeg model/LuSeg.py LuSeg_RGB",
    unused=("encoder_depth_", "skip_tranform_depth.", *UNUSED_REFERENCE_MODULES),
    unused_why=f"depth encoder, its stem-skip conv, depth decoder and fusion modules: {_NEVER_CALLED}",
    shape_keys=("encoder_depth", "logits_bn_relu"),
)


class _ConcatSkipNet(nn.Module):
    """ResNet encoder(s) for `modalities` + one five-block decoder with concatenated skips."""

    def __init__(self, modalities: tuple[str, ...], decoder: str, options: LusegRGBOptions) -> None:
        super().__init__()
        self.options = options
        self.modalities = modalities
        self.decoder_name = decoder
        encoder_depth, num_classes = options.encoder_depth, options.num_classes
        self.encoder_depth = encoder_depth
        self.num_classes = num_classes
        self.lovasz_classes = options.lovasz_classes
        self.lovasz_per_image = options.lovasz_per_image
        self.ignore_index = options.ignore_index
        # Recorded by runs: which encoders started from a pretrained file (None = random init).
        self.pretrained_from: dict[str, str | None] = {}
        for mod in modalities:
            resnet = build_resnet(
                encoder_depth, 3 if mod == "rgb" else 1, options.pretrained, options.encoder_width
            )
            attach_encoder(self, f"encoder_{mod}", resnet)
            self.pretrained_from[f"encoder_{mod}"] = resnet.pretrained_from
        c = out_channels(encoder_depth, options.encoder_width)
        n = len(modalities)
        stem = options.stem_skip_width
        for mod in modalities:
            self.add_module(f"skip_tranform_{mod}", conv3x3(c[0], stem))
        ins = (c[4], c[3], c[2], c[1], stem)
        outs = (c[3], c[2], c[1], stem, num_classes)
        for stage, cin, cout in zip((5, 4, 3, 2, 1), ins, outs):
            head = stage == 1
            block = UpBlock(
                cin, cout, bn_relu_out=options.logits_bn_relu or not head, bias=head and options.head_bias,
                icnr=options.upsample_init == "icnr",
            )  # fmt: skip
            self.add_module(f"deconv{stage}_{decoder}", block)
        # decoder_cat1..4 fuse at stages 5..2: concat [decoder, skip per modality] → conv3×3 → BN, no ReLU.
        for i, width in enumerate(outs[:4], start=1):
            self.add_module(f"decoder_cat{i}", conv3x3(width * (1 + n), width))
            self.add_module(f"decoder_bn{i}", nn.BatchNorm2d(width))

    def inputs(self, batch: Mapping[str, Any], mod: str) -> Tensor:
        x = batch[mod]
        check_input_size(x, type(self).__name__)
        return x

    def decode(self, bottleneck: Tensor, taps: list[list[Tensor]]) -> Tensor:
        """Decoder over the bottleneck map and each modality's taps [stem, layer1, layer2, layer3, layer4]."""
        d = self.decoder_name
        x = bottleneck
        for i, stage in enumerate((5, 4, 3, 2), start=1):
            x = getattr(self, f"deconv{stage}_{d}")(x)
            if stage == 2:
                skips = [getattr(self, f"skip_tranform_{m}")(t[0]) for m, t in zip(self.modalities, taps)]
            else:
                skips = [t[stage - 2] for t in taps]  # stage 5 ← layer3 … stage 3 ← layer1
            x = getattr(self, f"decoder_bn{i}")(
                getattr(self, f"decoder_cat{i}")(torch.cat([x, *skips], dim=1))
            )
        return getattr(self, f"deconv1_{d}")(x)

    def lovasz(self, logits: Tensor, labels: Tensor) -> Tensor:
        probs = F.softmax(logits.float(), dim=1)
        return lovasz_softmax(
            probs,
            labels,
            classes=self.lovasz_classes,
            per_image=self.lovasz_per_image,
            ignore_index=self.ignore_index,
        )

    def segmentation_loss(self, logits: Tensor, labels: Tensor) -> dict[str, Tensor]:
        """lovasz_weight · Lovász + ce_weight · CE(class_weights); the reference is Lovász alone (1, 0)."""
        o = self.options
        return segmentation_loss(
            logits, labels, lovasz_weight=o.lovasz_weight, ce_weight=o.ce_weight, class_weights=o.class_weights,
            ignore_index=self.ignore_index, lovasz_classes=self.lovasz_classes,
            lovasz_per_image=self.lovasz_per_image,
        )  # fmt: skip


class _SingleModalityNet(_ConcatSkipNet):
    """One encoder (`modality`) + the concatenated-skip decoder; Lovász-Softmax loss."""

    modality = "rgb"

    options_class = LusegRGBOptions

    def __init__(self, **values: Any) -> None:
        name = type(self).__name__
        m = self.modality
        super().__init__((m,), m, checked(name, make_options(self.options_class, name, values)))

    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        taps = encode(self, f"encoder_{self.modality}", self.inputs(batch, self.modality))
        return {"logits": self.decode(taps[4], [taps]), f"feat_{self.modality}": taps[4].flatten(1)}

    def loss(self, outputs: Mapping[str, Tensor], batch: Mapping[str, Any]) -> dict[str, Tensor]:
        terms = self.segmentation_loss(outputs["logits"], batch["label"])
        return {"total": terms.pop("seg"), **terms}


@register_model(
    "luseg_rgb",
    label="RGB only (LuSeg Stage I)",
    order=50,
    reference=LUSEG_RGB_REFERENCE,
    options=LusegRGBOptions,
)
class LusegRGB(_SingleModalityNet):
    """Stage I (reference LuSeg_RGB): RGB only, Lovász-Softmax loss."""

    modality = "rgb"

    def encode_rgb(self, rgb: Tensor) -> list[Tensor]:
        return encode(self, "encoder_rgb", rgb)


@register_model("luseg_depth", label="Depth only", order=60, options=LusegRGBOptions)
class LusegDepth(_SingleModalityNet):
    """Depth-only ablation network: the Stage I structure on a 1-channel depth encoder; Lovász loss."""

    modality = "depth"


def load_teacher(path: str | Path, encoder_depth: int, num_classes: int) -> LusegRGB:
    """The frozen Stage I network from a luseg_rgb state_dict file: eval mode, no gradients."""
    state = read_state_dict(path, "Stage I teacher checkpoint")
    # The decoder switches of the Stage I run, read from its keys and shapes (only the encoder is used).
    head_bn = "deconv1_rgb.transbn.weight" in state
    stem = state["skip_tranform_rgb.weight"].shape[0] if "skip_tranform_rgb.weight" in state else None
    first = state.get("encoder_rgb_conv1.weight")
    width = 1.0 if first is None else first.shape[0] / 64
    teacher = LusegRGB(
        encoder_depth=encoder_depth, num_classes=num_classes, logits_bn_relu=head_bn, stem_skip_width=stem,
        head_bias="deconv1_rgb.transconv.bias" in state, encoder_width=width,
    )  # fmt: skip
    load_state(
        teacher, state, path, f"the Stage I network luseg_rgb (ResNet-{encoder_depth}, {num_classes} classes)"
    )
    teacher.requires_grad_(False)
    return teacher.eval()


@register_model(
    "luseg", label="LuSeg", order=40, teacher="luseg_rgb", reference=LUSEG_REFERENCE, options=LusegOptions
)
class Luseg(_ConcatSkipNet):
    """Stage II = the final LuSeg (reference LuSeg_S).

    forward(batch) → {"logits", "feat_rgb", "feat_depth"} (+ "feat_teacher" when training with λ > 0);
    features are the flattened layer4 maps [B, C·h·w]. loss → {"total", "lovasz", "contrastive"}.

    The Stage I teacher is held outside the module tree: not in parameters(), not in state_dict(),
    always in eval mode with requires_grad False, moved along by .to()/.cuda() (via `_apply`), and run
    under no_grad only in training mode with λ > 0 — so eval forward is the same graph for any λ.
    """

    def __init__(self, **values: Any) -> None:
        o = checked("luseg", make_options(LusegOptions, type(self).__name__, values))
        super().__init__(("rgb", "depth"), "rgb", o)
        contrast_source, contrastive_weight, temperature = (
            o.contrast_source,
            o.contrastive_weight,
            o.temperature,
        )
        stage2_rgb_init, teacher_checkpoint, encoder_depth, num_classes = (
            o.stage2_rgb_init, o.teacher_checkpoint, o.encoder_depth, o.num_classes
        )  # fmt: skip
        self.contrast_source = contrast_source
        self.contrastive_weight = float(contrastive_weight)
        self.temperature = float(temperature)
        self.stage2_rgb_init = stage2_rgb_init
        self.teacher_checkpoint = teacher_checkpoint
        self._set_teacher(None)
        needs_teacher = self.contrastive_weight > 0 or stage2_rgb_init == "stage1"
        if teacher_checkpoint is not None and needs_teacher:
            teacher = load_teacher(teacher_checkpoint, encoder_depth, num_classes)
            if stage2_rgb_init == "stage1":
                self._copy_rgb_encoder(teacher)
            if self.contrastive_weight > 0:
                self._set_teacher(teacher)

    # --- the teacher, kept outside the module tree -------------------------------------------------
    def _set_teacher(self, teacher: LusegRGB | None) -> None:
        object.__setattr__(self, "_teacher", teacher)  # bypasses nn.Module registration on purpose

    @property
    def teacher(self) -> LusegRGB | None:
        return self._teacher

    def _copy_rgb_encoder(self, teacher: LusegRGB) -> None:
        own = self.state_dict()
        with torch.no_grad():
            for key, value in teacher.state_dict().items():
                if key.startswith("encoder_rgb_"):
                    own[key].copy_(value)
        self.pretrained_from["encoder_rgb"] = f"stage1:{self.teacher_checkpoint}"

    def _apply(self, fn, recurse=True):  # .to(), .cuda(), .float(), channels_last … move the teacher too
        super()._apply(fn, recurse)
        if self._teacher is not None:
            self._teacher._apply(fn, recurse)
        return self

    def train(self, mode: bool = True) -> Luseg:
        super().train(mode)
        if self._teacher is not None:
            self._teacher.eval()  # BN running statistics of the teacher never change
        return self

    # --- forward and loss ---------------------------------------------------------------------------
    def forward(self, batch: Mapping[str, Any]) -> dict[str, Tensor]:
        # Building without a teacher is fine (parameter counts, inference); training needs it when
        # CDFM is on (λ > 0) or the RGB encoder is to start from Stage I.
        needs_teacher = self.contrastive_weight > 0 or self.stage2_rgb_init == "stage1"
        if self.training and needs_teacher and self.teacher_checkpoint is None:
            raise LusegError(TEACHER_MISSING)
        rgb_taps = encode(self, "encoder_rgb", self.inputs(batch, "rgb"))
        depth_taps = encode(self, "encoder_depth", self.inputs(batch, "depth"))
        logits = self.decode(self.fuse_bottleneck(rgb_taps[4], depth_taps[4]), [rgb_taps, depth_taps])
        out = {"logits": logits, "feat_rgb": rgb_taps[4].flatten(1), "feat_depth": depth_taps[4].flatten(1)}
        if self.training and self.contrastive_weight > 0:
            with torch.no_grad():
                out["feat_teacher"] = self._teacher.encode_rgb(batch["rgb"])[4].flatten(1)
        return out

    def fuse_bottleneck(self, rgb: Tensor, depth: Tensor) -> Tensor:
        """The bottleneck fusion: element-wise sum of the two layer4 maps, as the reference. Variants override it."""
        return rgb + depth

    def loss(self, outputs: Mapping[str, Tensor], batch: Mapping[str, Any]) -> dict[str, Tensor]:
        terms = self.segmentation_loss(outputs["logits"], batch["label"])
        seg = terms.pop("seg")
        if "feat_teacher" in outputs:
            anchors = outputs["feat_depth" if self.contrast_source == "depth" else "feat_rgb"]
            con = nt_xent(anchors.float(), outputs["feat_teacher"].float(), temperature=self.temperature)
        else:  # eval mode or λ = 0: no CDFM term (validation logs the segmentation loss only, as the reference)
            con = seg.new_zeros(())
        return {"total": seg + self.contrastive_weight * con, **terms, "contrastive": con}
