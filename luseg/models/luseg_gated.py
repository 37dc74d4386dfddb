"""Example fusion variant (not in the paper): LuSeg Stage II with a learned gate at the bottleneck.

The reference fuses the two layer4 maps by a plain sum. Here a 1×1 convolution over
both maps predicts a per-pixel, per-channel gate g and the bottleneck becomes 2·(g·rgb + (1−g)·depth).
The gate starts at exactly 0.5 (zero-initialised conv), so an untrained `luseg_gated` equals `luseg`;
training decides how much each modality contributes where. Everything else — encoders, decoder, the
frozen Stage I teacher and the CDFM loss — is inherited unchanged.

It is also the template for adding a variant; three steps, nothing else to edit:
1. this module in `luseg/models/` (the registry imports every module of the package);
2. `experiments/models/luseg_gated.yaml` (its config, recipes and per-profile sizes);
3. a row `{label: ..., model: luseg_gated}` in a sweep (`experiments/sweeps/variants.yaml`).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn

from luseg.models.luseg import Luseg
from luseg.models.luseg_options import LusegOptions
from luseg.models.registry import register_model
from luseg.nn.resnet import out_channels


@register_model(
    "luseg_gated", label="LuSeg, gated bottleneck fusion", order=45, teacher="luseg_rgb", options=LusegOptions
)
class LusegGated(Luseg):
    """`luseg` with a gated bottleneck fusion; takes the same keyword arguments as `luseg`."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        channels = out_channels(self.encoder_depth, self.options.encoder_width)[4]
        self.bottleneck_gate = nn.Conv2d(2 * channels, channels, kernel_size=1)
        nn.init.zeros_(self.bottleneck_gate.weight)  # gate = sigmoid(0) = 0.5: starts as the plain sum
        nn.init.zeros_(self.bottleneck_gate.bias)

    def fuse_bottleneck(self, rgb: Tensor, depth: Tensor) -> Tensor:
        gate = torch.sigmoid(self.bottleneck_gate(torch.cat([rgb, depth], dim=1)))
        return 2 * (gate * rgb + (1 - gate) * depth)
