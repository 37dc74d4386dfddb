"""Decoder building blocks shared by LuSeg and InconSeg.

`UpBlock` is the reference class `upbolckV1` (sic) of nubot-nudt/LuSeg and lab-sun/InconSeg, with the
reference module names (conv1/bn1 … transconv/transbn, se.fc1/se.bn1/se.fc2) so released checkpoints
map key for key. It is generic in widths: `UpBlock(cin, cout)` with mid width m = cin/2 and SE hidden
width m/2, so every ResNet depth works (BasicBlock widths 64/64/128/256/512 for 18/34).

The decoders upsample by exactly ×2 five times with no cropping or interpolation, so the input height
and width must be multiples of 32 (`check_input_size`).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from luseg.errors import LusegError

STRIDE = 32  # total down-sampling of the ResNet encoders = total up-sampling of the decoders


def check_input_size(x: Tensor, model: str = "model") -> None:
    """Raise a LusegError naming the expected shape when H or W is not a multiple of 32."""
    h, w = x.shape[-2:]
    if h % STRIDE or w % STRIDE:
        raise LusegError(
            f"{model}: input height and width must be multiples of {STRIDE} (the decoder upsamples ×2 five "
            f"times), got {h}×{w}; e.g. resize to {max(STRIDE, round(h / STRIDE) * STRIDE)}×"
            f"{max(STRIDE, round(w / STRIDE) * STRIDE)}"
        )


def conv3x3(cin: int, cout: int) -> nn.Conv2d:
    """3×3 conv, stride 1, padding 1, with bias (every decoder conv of the reference has a bias)."""
    return nn.Conv2d(cin, cout, 3, padding=1, bias=True)


def icnr_init(conv: nn.ConvTranspose2d) -> None:
    """Copy the first tap of a stride-s transposed conv's s×s kernel to every tap (and zero its bias)."""
    with torch.no_grad():
        conv.weight.copy_(conv.weight[:, :, :1, :1].expand_as(conv.weight))
        if conv.bias is not None:
            conv.bias.zero_()


class SqueezeExcite(nn.Module):
    """Reference class SE_fz: avg-pool → Linear(c→c/2) → BatchNorm1d → ReLU → Linear(c/2→c) → sigmoid → scale.

    BatchNorm1d in training mode needs more than one sample, so a training batch of 1 is refused here
    with a readable error rather than torch's generic one (the reference has the same limit).
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        hidden = channels // 2
        self.fc1 = nn.Linear(channels, hidden)
        self.bn1 = nn.BatchNorm1d(hidden)
        self.relu = nn.ReLU(inplace=True)
        self.fc2 = nn.Linear(hidden, channels)
        self.sigmoid = nn.Sigmoid()

    def forward(self, x: Tensor) -> Tensor:
        if self.training and x.shape[0] < 2:
            raise LusegError(
                "training batch size must be at least 2: the decoder's squeeze-excitation BatchNorm1d "
                "needs more than one sample (a quirk of the reference decoder)"
            )
        w = x.mean(dim=(2, 3))
        w = self.sigmoid(self.fc2(self.relu(self.bn1(self.fc1(w)))))
        return x * w[:, :, None, None]


class UpBlock(nn.Module):
    """Reference upbolckV1: [B, cin, h, w] → [B, cout, 2h, 2w].

    Main path 3×(conv3×3 + bias → BN → ReLU) to m = cin/2 channels, plus a 1×1 shortcut (conv + bias →
    BN → ReLU), summed, squeeze-excitation, then ConvTranspose2d(k2, s2, no bias) → BN → ReLU.
    `bn_relu_out=False` drops the final BN and ReLU (used for the classification head when the
    reference's non-negative "logits" quirk is switched off: the reference head ends in BN + ReLU, so its
    logits are ≥ 0).
    Project switches, both off in the reference: `bias=True` gives the transposed conv a bias
    (without BN after it, a head without bias cannot learn class priors); `icnr=True` starts the four
    taps of the 2×2 stride-2 kernel equal (ICNR, Aitken et al. 2017), so at init the block is nearest
    upsampling of a 1×1 conv instead of four unrelated kernels that paint a checkerboard.
    """

    def __init__(
        self, cin: int, cout: int, bn_relu_out: bool = True, bias: bool = False, icnr: bool = False
    ) -> None:
        super().__init__()
        if cin % 4:
            raise LusegError(
                f"UpBlock input width must be a multiple of 4 (mid = cin/2, SE = cin/4), got {cin}"
            )
        mid = cin // 2
        self.conv1 = conv3x3(cin, mid)
        self.bn1 = nn.BatchNorm2d(mid)
        self.conv2 = conv3x3(mid, mid)
        self.bn2 = nn.BatchNorm2d(mid)
        self.conv3 = conv3x3(mid, mid)
        self.bn3 = nn.BatchNorm2d(mid)
        self.shortcutconv = nn.Conv2d(cin, mid, 1, bias=True)
        self.shortcutbn = nn.BatchNorm2d(mid)
        self.relu = nn.ReLU(inplace=True)
        self.se = SqueezeExcite(mid)
        self.transconv = nn.ConvTranspose2d(mid, cout, kernel_size=2, stride=2, padding=0, bias=bias)
        if icnr:
            icnr_init(self.transconv)
        self.bn_relu_out = bn_relu_out
        self.transbn = nn.BatchNorm2d(cout) if bn_relu_out else None

    def forward(self, x: Tensor) -> Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.relu(self.bn3(self.conv3(out)))
        out = out + self.relu(self.shortcutbn(self.shortcutconv(x)))
        out = self.transconv(self.se(out))
        if self.transbn is not None:
            out = self.relu(self.transbn(out))
        return out
