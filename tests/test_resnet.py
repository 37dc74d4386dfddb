"""luseg.nn.resnet: torchvision layout, taps, checkpoint loading, the channel-mean depth stem."""

from __future__ import annotations

import pytest
import torch

from luseg.errors import LusegError
from luseg.nn.resnet import ResNet, build_resnet, mean_stem_from_rgb, out_channels

# torchvision's architecture table (He et al. 2016): block type and blocks per stage.
ARCH = {
    18: ("basic", [2, 2, 2, 2]),
    34: ("basic", [3, 4, 6, 3]),
    50: ("bottleneck", [3, 4, 6, 3]),
    101: ("bottleneck", [3, 4, 23, 3]),
    152: ("bottleneck", [3, 8, 36, 3]),
}
# Published torchvision parameter totals (with the 1000-class fc), e.g. resnet152: 60,192,808.
TORCHVISION_PARAMS = {18: 11_689_512, 34: 21_797_672, 50: 25_557_032, 101: 44_549_160, 152: 60_192_808}
BN = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")


def expected_keys(depth: int, fc: bool = False) -> list[str]:
    """torchvision's state_dict keys of resnet<depth>, written from the architecture description."""
    kind, counts = ARCH[depth]
    convs = 2 if kind == "basic" else 3
    keys = ["conv1.weight", *(f"bn1.{b}" for b in BN)]
    for stage, count in enumerate(counts, start=1):
        for i in range(count):
            p = f"layer{stage}.{i}"
            for c in range(1, convs + 1):
                keys += [f"{p}.conv{c}.weight", *(f"{p}.bn{c}.{b}" for b in BN)]
            # The first block of a stage projects when it strides (stages 2-4) or widens (bottleneck).
            if i == 0 and (stage > 1 or kind == "bottleneck"):
                keys += [f"{p}.downsample.0.weight", *(f"{p}.downsample.1.{b}" for b in BN)]
    if fc:
        keys += ["fc.weight", "fc.bias"]
    return keys


@pytest.mark.parametrize("depth", sorted(ARCH))
def test_keys_and_parameter_counts_match_torchvision(depth):
    with torch.device("meta"):
        model = ResNet(depth, num_classes=1000)
        encoder = build_resnet(depth)
    assert list(model.state_dict()) == expected_keys(depth, fc=True)
    assert list(encoder.state_dict()) == expected_keys(depth)
    assert sum(p.numel() for p in model.parameters()) == TORCHVISION_PARAMS[depth]
    fc = 512 * (1 if depth < 50 else 4) * 1000 + 1000
    assert sum(p.numel() for p in encoder.parameters()) == TORCHVISION_PARAMS[depth] - fc
    if depth >= 50:  # v1.5: the stride sits in the 3×3 conv, not the first 1×1
        assert model.layer2[0].conv1.stride == (1, 1) and model.layer2[0].conv2.stride == (2, 2)
        assert tuple(model.layer1[0].conv2.weight.shape) == (64, 64, 3, 3)


@pytest.mark.parametrize("depth", [18, 34, 50, 101, 152])
def test_tap_shapes(depth):
    # 18/34/50 run for real; 101/152 only differ in block counts, checked on the meta device.
    device = "cpu" if depth <= 50 else "meta"
    with torch.device(device):
        model = build_resnet(depth).eval()
        x = torch.zeros(1, 3, 64, 96)
    with torch.no_grad():
        taps = model.forward_features(x)
    sizes = [(32, 48), (16, 24), (8, 12), (4, 6), (2, 3)]
    assert [tuple(t.shape) for t in taps] == [(1, c, *s) for c, s in zip(out_channels(depth), sizes)]
    assert out_channels(depth) == ([64, 64, 128, 256, 512] if depth < 50 else [64, 256, 512, 1024, 2048])
    if device == "cpu":
        assert taps[0].min() >= 0  # the stem tap is taken after the ReLU, before the max-pool


def test_checkpoint_loads_without_renaming_and_fc_is_ignored(tmp_path):
    torch.manual_seed(0)
    source = ResNet(18, num_classes=1000)  # torchvision layout, fc included
    path = tmp_path / "resnet18.pth"
    torch.save(source.state_dict(), path)

    rgb = build_resnet(18, pretrained=str(path))
    assert rgb.pretrained_from == str(path)
    assert rgb.fc is None and "fc.weight" not in rgb.state_dict()
    for key, value in rgb.state_dict().items():
        assert torch.equal(value, source.state_dict()[key]), key

    depth = build_resnet(18, in_channels=1, pretrained=path)
    expected = source.conv1.weight.detach().mean(dim=1, keepdim=True)
    assert depth.conv1.weight.shape == (64, 1, 7, 7)
    assert torch.equal(depth.conv1.weight.detach(), expected)  # the mean, not the sum
    assert torch.equal(depth.layer3[1].conv2.weight, source.layer3[1].conv2.weight)
    assert torch.equal(depth.bn1.running_var, source.bn1.running_var)  # depth reuses the RGB stem's BN

    x = torch.rand(1, 1, 64, 64)
    with torch.no_grad():  # a 1-channel image equals a grey 3-channel image through the mean stem, ×3
        a = depth.eval().conv1(x) * 3
        b = rgb.eval().conv1(x.expand(1, 3, 64, 64))
    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)


def test_random_weights_are_recorded_and_depth_stem_is_a_channel_mean():
    model = build_resnet(34, in_channels=1)
    assert model.pretrained_from is None
    assert model.conv1.weight.shape == (64, 1, 7, 7)
    # mean of 3 i.i.d. Kaiming kernels (fan_out = 64·49): std = sqrt(2 / 3136) / sqrt(3)
    expected = (2 / (64 * 49)) ** 0.5 / 3**0.5
    assert abs(model.conv1.weight.std().item() / expected - 1) < 0.1


def test_mean_stem_from_rgb():
    w = torch.arange(2 * 3 * 1 * 1, dtype=torch.float32).reshape(2, 3, 1, 1)
    assert mean_stem_from_rgb(w).flatten().tolist() == [1.0, 4.0]
    with pytest.raises(LusegError, match="3, k, k"):
        mean_stem_from_rgb(torch.zeros(2, 1, 3, 3))


def test_bad_checkpoints_are_clear_errors(tmp_path):
    with pytest.raises(LusegError, match="not found"):
        build_resnet(18, pretrained=tmp_path / "missing.pth")
    other = tmp_path / "resnet34.pth"
    torch.save(ResNet(34).state_dict(), other)
    with pytest.raises(LusegError, match="does not match a ResNet-18 in torchvision layout"):
        build_resnet(18, pretrained=other)
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(LusegError, match="cannot read"):
        build_resnet(18, pretrained=junk)
    with pytest.raises(LusegError, match="not supported"):
        build_resnet(20)
