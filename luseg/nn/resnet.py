"""ResNet 18/34/50/101/152 with torchvision's module names.

Written here (no torchvision dependency) with the exact torchvision layout — `conv1`, `bn1`, `relu`,
`maxpool`, `layer1`…`layer4` of BasicBlock / Bottleneck ("v1.5": the stride sits in the 3×3 conv),
`downsample.0` / `downsample.1` — so a torchvision checkpoint file (a state_dict saved with
`torch.save`) loads with no renaming; its `fc.*` entries are ignored because the encoders have no
classifier. Nothing is downloaded: `pretrained` is a local file path, or None for random weights
(torchvision's initialisation), and the built model records which in `pretrained_from`.

The encoders return five taps (`forward_features`): the stem after ReLU and before the max-pool
(1/2), then layer1 (1/4), layer2 (1/8), layer3 (1/16), layer4 (1/32). A 1-channel (depth) stem is
the mean over the three input channels of the 3-channel kernel: an average, not a sum, no rescaling.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor, nn

from luseg.errors import LusegError
from luseg.nn.weights import load_weights

# Block type and blocks per stage, as in torchvision (He et al. 2016, table 1).
BLOCK_COUNTS: dict[int, tuple[str, tuple[int, int, int, int]]] = {
    18: ("basic", (2, 2, 2, 2)),
    34: ("basic", (3, 4, 6, 3)),
    50: ("bottleneck", (3, 4, 6, 3)),
    101: ("bottleneck", (3, 4, 23, 3)),
    152: ("bottleneck", (3, 8, 36, 3)),
}
WIDTHS = (64, 128, 256, 512)  # base width of layer1..layer4


def out_channels(depth: int, width: float = 1.0) -> list[int]:
    """Channels of the five taps [stem, layer1, layer2, layer3, layer4] for a ResNet `depth` whose
    widths are scaled by `width` (1.0 = the standard ResNet)."""
    kind, _ = _spec(depth)
    expansion = 1 if kind == "basic" else 4
    return [scaled(64, width), *(scaled(w, width) * expansion for w in WIDTHS)]


def scaled(channels: int, width: float) -> int:
    """`channels` × `width`, rounded to a multiple of 8 (at least 8)."""
    if not 0 < width <= 1:
        raise LusegError(f"ResNet width multiplier must be in (0, 1], got {width!r}")
    return max(8, round(channels * width / 8) * 8)


def _spec(depth: int) -> tuple[str, tuple[int, int, int, int]]:
    if depth not in BLOCK_COUNTS:
        raise LusegError(f"ResNet depth {depth} is not supported (choose from {sorted(BLOCK_COUNTS)})")
    return BLOCK_COUNTS[depth]


def _conv3x3(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1, bias=False)


def _conv1x1(cin: int, cout: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(cin, cout, 1, stride=stride, bias=False)


class BasicBlock(nn.Module):
    """Two 3×3 convs (ResNet-18/34)."""

    expansion = 1

    def __init__(self, cin: int, width: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = _conv3x3(cin, width, stride)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = _conv3x3(width, width)
        self.bn2 = nn.BatchNorm2d(width)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1×1 → 3×3 (stride here: torchvision's v1.5) → 1×1 ×4 (ResNet-50/101/152)."""

    expansion = 4

    def __init__(self, cin: int, width: int, stride: int = 1, downsample: nn.Module | None = None) -> None:
        super().__init__()
        self.conv1 = _conv1x1(cin, width)
        self.bn1 = nn.BatchNorm2d(width)
        self.conv2 = _conv3x3(width, width, stride)
        self.bn2 = nn.BatchNorm2d(width)
        self.conv3 = _conv1x1(width, width * self.expansion)
        self.bn3 = nn.BatchNorm2d(width * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


def stem_conv(in_channels: int, channels: int = 64) -> nn.Conv2d:
    """The 7×7 stride-2 stem conv (no bias)."""
    return nn.Conv2d(in_channels, channels, 7, stride=2, padding=3, bias=False)


def mean_stem_from_rgb(weight: Tensor) -> Tensor:
    """A 1-channel stem kernel from a 3-channel one: the mean over input channels (64×3×7×7 → 64×1×7×7)."""
    if weight.dim() != 4 or weight.shape[1] != 3:
        raise LusegError(f"mean_stem_from_rgb expects a [C, 3, k, k] kernel, got {list(weight.shape)}")
    return weight.mean(dim=1, keepdim=True)


def run_stages(
    conv1: nn.Module,
    bn1: nn.Module,
    relu: nn.Module,
    maxpool: nn.Module,
    layers: Sequence[nn.Module],
    x: Tensor,
) -> list[Tensor]:
    """The five taps of a ResNet given its parts (used by networks that hold the parts under their own
    names, e.g. LuSeg's `encoder_rgb_conv1` …): [stem after ReLU before maxpool, layer1 … layer4]."""
    stem = relu(bn1(conv1(x)))
    taps = [stem]
    out = maxpool(stem)
    for layer in layers:
        out = layer(out)
        taps.append(out)
    return taps


class ResNet(nn.Module):
    """A torchvision-layout ResNet without the classifier (unless `num_classes` is given)."""

    def __init__(
        self, depth: int, in_channels: int = 3, num_classes: int | None = None, width: float = 1.0
    ) -> None:
        super().__init__()
        kind, counts = _spec(depth)
        block = BasicBlock if kind == "basic" else Bottleneck
        self.depth = depth
        self.in_channels = in_channels
        self.width = width
        self.out_channels = out_channels(depth, width)
        self.pretrained_from: str | None = None
        stem = scaled(64, width)
        self.conv1 = stem_conv(in_channels, stem)
        self.bn1 = nn.BatchNorm2d(stem)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        cin = stem
        for i, (base, count) in enumerate(zip(WIDTHS, counts)):
            stride = 1 if i == 0 else 2
            layer, cin = _make_layer(block, cin, scaled(base, width), count, stride)
            self.add_module(f"layer{i + 1}", layer)
        if num_classes is not None:
            self.avgpool = nn.AdaptiveAvgPool2d(1)
            self.fc = nn.Linear(cin, num_classes)
        else:
            self.avgpool = None
            self.fc = None
        _init_like_torchvision(self)
        if in_channels == 1:
            # The random 1-channel stem follows the same rule as the pretrained one: the channel mean
            # of a (here freshly initialised) 3-channel kernel, so both cases have the same scale.
            with torch.no_grad():
                rgb = stem_conv(3, stem).weight
                nn.init.kaiming_normal_(rgb, mode="fan_out", nonlinearity="relu")
                self.conv1.weight.copy_(mean_stem_from_rgb(rgb))

    def layers(self) -> list[nn.Module]:
        return [self.layer1, self.layer2, self.layer3, self.layer4]

    def forward_features(self, x: Tensor) -> list[Tensor]:
        """[stem (after ReLU, before maxpool), layer1, layer2, layer3, layer4]."""
        return run_stages(self.conv1, self.bn1, self.relu, self.maxpool, self.layers(), x)

    def forward(self, x: Tensor) -> Tensor:
        out = self.forward_features(x)[-1]
        if self.fc is None:
            return out
        return self.fc(torch.flatten(self.avgpool(out), 1))


def _make_layer(
    block: type[nn.Module], cin: int, width: int, count: int, stride: int
) -> tuple[nn.Sequential, int]:
    cout = width * block.expansion
    downsample = None
    if stride != 1 or cin != cout:
        downsample = nn.Sequential(_conv1x1(cin, cout, stride), nn.BatchNorm2d(cout))
    blocks = [block(cin, width, stride, downsample)]
    blocks += [block(cout, width) for _ in range(count - 1)]
    return nn.Sequential(*blocks), cout


def _init_like_torchvision(model: nn.Module) -> None:
    for m in model.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


def torchvision_filter(state: dict[str, Tensor], model: nn.Module) -> dict[str, Tensor]:
    """A torchvision ResNet file in this encoder's layout: `fc.*` dropped without a classifier, a 3-channel
    stem made the channel mean for a 1-channel model, and the BatchNorm step counters that older
    torchvision files lack kept from the model (BatchNorm reads them only when its momentum is None)."""
    if model.fc is None:
        state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    stem = state.get("conv1.weight")
    if model.in_channels == 1 and stem is not None and stem.dim() == 4 and stem.shape[1] == 3:
        state = {**state, "conv1.weight": mean_stem_from_rgb(stem)}
    counters = {k: v for k, v in model.state_dict().items() if k.endswith("num_batches_tracked")}
    return {**counters, **state}


def load_resnet_weights(model: ResNet, path: str | Path) -> None:
    """Load a torchvision-layout ResNet state_dict file into `model` (`torchvision_filter`), exactly."""
    path = Path(path)
    if not path.is_file():
        raise LusegError(
            f"{path}: pretrained ResNet weights not found (set model.pretrained to a local file)"
        )
    target = f"a ResNet-{model.depth} in torchvision layout"
    load_weights(model, path, file="ResNet checkpoint", target=target, filter_fn=torchvision_filter)
    model.pretrained_from = str(path)


def build_resnet(
    depth: int, in_channels: int = 3, pretrained: str | Path | None = None, width: float = 1.0
) -> ResNet:
    """A ResNet-`depth` encoder (no classifier) with `in_channels` (3 = RGB, 1 = depth), optionally
    initialised from a local torchvision checkpoint file. `model.pretrained_from` records
    the file, or None for random weights. `width` < 1 scales every layer (a CPU-budget switch, not a
    torchvision model: it takes no pretrained file)."""
    if in_channels not in (1, 3):
        raise LusegError(f"ResNet in_channels must be 1 or 3, got {in_channels}")
    if pretrained is not None and width != 1.0:
        raise LusegError(f"pretrained ResNet weights need width 1.0, got width {width}")
    model = ResNet(depth, in_channels, width=width)
    if pretrained is not None:
        load_resnet_weights(model, pretrained)
    return model


ENCODER_PARTS = ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4")


def attach_encoder(owner: nn.Module, prefix: str, resnet: ResNet) -> None:
    """Register `resnet`'s parts on `owner` as `<prefix>_conv1`, `<prefix>_bn1`, … `<prefix>_layer4`.

    The RTFNet-lineage networks (InconSeg, LuSeg) keep their encoders flat under these names, so their
    released checkpoints have keys such as `encoder_rgb_layer1.0.conv1.weight`.
    """
    for part in ENCODER_PARTS:
        owner.add_module(f"{prefix}_{part}", getattr(resnet, part))


def encode(owner: nn.Module, prefix: str, x: Tensor) -> list[Tensor]:
    """The five taps of the encoder registered on `owner` under `prefix` (see `attach_encoder`)."""
    parts = [getattr(owner, f"{prefix}_{part}") for part in ENCODER_PARTS]
    return run_stages(*parts[:4], parts[4:], x)
