"""InconSeg baseline (baselines/inconseg.py): residual target, every intermediate shape, per-module counts,
compute, the loss, and a tiny overfit."""

from __future__ import annotations

import pytest
import torch
from conftest import overfit, synthetic_frames
from torch.utils.flop_counter import FlopCounterMode

from baselines.inconseg import OUTPUT_NAMES, downsample_labels, residual_target
from luseg.models import build_model


def params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_residual_target_on_hand_built_predictions():
    # 1×3×1×4 logits whose argmax is [0, 1, 2, 1]
    pre = torch.tensor(
        [[[[5.0, 0.0, 0.0, 0.0]], [[0.0, 5.0, 0.0, 5.0]], [[0.0, 0.0, 5.0, 0.0]]]], requires_grad=True
    )
    labels = torch.tensor([[[0, 2, 2, 255]]])
    # right (0 = 0) → 0; wrong (1 ≠ 2) → 2; right (2 = 2) → 0; ignored stays ignored
    assert residual_target(pre, labels).tolist() == [[[0, 2, 0, 255]]]
    labels = torch.tensor([[[1, 1, 0, 0]]])
    # wrong on a background pixel: target 0 (background always 0); wrong obstacle → its class id
    assert residual_target(pre, labels).tolist() == [[[1, 0, 0, 0]]]
    assert not residual_target(pre, labels).requires_grad


def test_downsample_labels_takes_the_top_left_of_each_cell():
    y = torch.arange(16).reshape(1, 4, 4)
    assert downsample_labels(y, 2).tolist() == [[[0, 2], [8, 10]]]
    assert downsample_labels(y, 4).tolist() == [[[0]]]
    nearest = torch.nn.functional.interpolate(y[:, None].float(), scale_factor=0.5, mode="nearest")
    assert downsample_labels(y, 2).tolist() == nearest[:, 0].long().tolist()  # = PyTorch "nearest"


def capture_shapes(h: int, w: int) -> tuple[dict, dict]:
    """ResNet-152 InconSeg on the meta device: output shapes and every module output of the reference."""
    with torch.device("meta"):
        model = build_model({"name": "inconseg"}).eval()
        b = {"rgb": torch.zeros(1, 3, h, w), "depth": torch.zeros(1, 1, h, w)}
    shapes: dict[str, tuple] = {}
    names = [
        f"encoder_{m}_{p}" for m in ("rgb", "depth") for p in ("relu", "layer1", "layer2", "layer3", "layer4")
    ]
    names += [f"deconv{i}_{m}" for i in range(1, 6) for m in ("rgb", "depth")] + [
        "fusion3",
        "fusion2",
        "fusion1",
    ]

    def hook(name):
        def record(_module, _inp, out):
            shapes[name] = tuple(o.shape for o in out) if isinstance(out, tuple) else tuple(out.shape)

        return record

    for name in names:
        getattr(model, name).register_forward_hook(hook(name))
    with torch.no_grad():
        out = model(b)
    return {k: tuple(v.shape) for k, v in out.items()}, shapes


@pytest.mark.parametrize(("h", "w"), [(288, 512), (480, 640)])
def test_every_intermediate_shape(h, w):
    out, shapes = capture_shapes(h, w)
    k = 3
    assert list(out) == list(OUTPUT_NAMES)
    full, half, quarter = (1, k, h, w), (1, k, h // 2, w // 2), (1, k, h // 4, w // 4)
    assert out == {
        "logits_depth": full,
        "logits": full,
        "pre1": full,
        "res1": full,
        "pre2": half,
        "res2": half,
        "pre3": quarter,
        "res3": quarter,
    }
    for m in ("rgb", "depth"):
        # encoder taps s1..s5: 64@1/2 (stem, before max-pool), 256@1/4, 512@1/8, 1024@1/16, 2048@1/32
        assert shapes[f"encoder_{m}_relu"] == (1, 64, h // 2, w // 2)
        for i, (c, f) in enumerate([(256, 4), (512, 8), (1024, 16), (2048, 32)], start=1):
            assert shapes[f"encoder_{m}_layer{i}"] == (1, c, h // f, w // f)
        # decoder stages: D5 1024@1/16, D4 512@1/8, D3 256@1/4, D2 128@1/2, D1 K@1
        for i, (c, f) in {5: (1024, 16), 4: (512, 8), 3: (256, 4), 2: (128, 2), 1: (k, 1)}.items():
            assert shapes[f"deconv{i}_{m}"] == (1, c, h // f, w // f)
    # RGF returns (pre, res, fused)
    assert shapes["fusion3"] == (quarter, quarter, (1, 256, h // 4, w // 4))
    assert shapes["fusion2"] == (half, half, (1, 128, h // 2, w // 2))
    assert shapes["fusion1"] == (full, full, full)


def test_per_module_counts_and_compute_at_resnet152():
    with torch.device("meta"):
        model = build_model({"name": "inconseg"})
        b = {"rgb": torch.zeros(1, 3, 288, 512), "depth": torch.zeros(1, 1, 288, 512)}
    enc = {
        m: sum(params(c) for n, c in model.named_children() if n.startswith(f"encoder_{m}_"))
        for m in ("rgb", "depth")
    }
    assert enc == {"rgb": 58_143_808, "depth": 58_137_536}  # the reference's counts
    for m in ("rgb", "depth"):
        counts = [params(getattr(model, f"deconv{i}_{m}")) for i in (5, 4, 3, 2, 1)]
        assert counts == [45_105_664, 11_280_640, 2_822_272, 706_624, 161_446]  # the reference's counts
        assert params(getattr(model, f"skip_tranform_{m}")) == 73_856
    assert [params(model.fusion3), params(model.fusion2), params(model.fusion1)] == [
        199_514,
        50_650,
        114,
    ]  # the reference's counts
    counter = FlopCounterMode(display=False)
    model.eval()
    with counter, torch.no_grad():
        model(b)
    assert round(counter.get_total_flops() / 1e9, 1) == 277.7  # the reference: 277.7 GFLOPs at 1×4×288×512


def small_batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    label = torch.randint(0, 3, (2, 64, 96), generator=g)
    label[:, :8, :8] = 255
    return {
        "rgb": torch.rand(2, 3, 64, 96, generator=g),
        "depth": torch.rand(2, 1, 64, 96, generator=g),
        "label": label,
    }


@pytest.mark.parametrize("depth", [18, 34])
def test_loss_terms_and_backward(depth):
    torch.manual_seed(0)
    model = build_model({"name": "inconseg", "encoder_depth": depth})
    b = small_batch()
    out = model(b)
    assert out["logits"].shape == (2, 3, 64, 96) and out["pre3"].shape == (2, 3, 16, 24)
    assert out["logits_depth"].min() >= 0 and out["pre1"].min() >= 0  # BN+ReLU'd last up-blocks
    losses = model.loss(out, b)
    terms = ["ce_depth", "ce_final", "ce_pre1", "ce_res1", "ce_pre2", "ce_res2", "ce_pre3", "ce_res3"]
    assert list(losses) == ["total", *terms]
    torch.testing.assert_close(losses["total"], sum(losses[t] for t in terms))  # all weights 1 (reference)
    assert all(torch.isfinite(v) for v in losses.values())
    # the residual term is the CE against the target built from pre1's own argmax
    y = b["label"]
    expected = torch.nn.functional.cross_entropy(
        out["res1"], residual_target(out["pre1"], y), ignore_index=255
    )
    torch.testing.assert_close(losses["ce_res1"], expected)
    losses["total"].backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters())


def test_depth_stream_never_sees_rgb():
    torch.manual_seed(0)
    model = build_model({"name": "inconseg", "encoder_depth": 18}).eval()
    b = small_batch()
    with torch.no_grad():
        a = model(b)
        c = model({**b, "rgb": torch.rand_like(b["rgb"])})
    assert torch.equal(a["logits_depth"], c["logits_depth"])
    assert not torch.equal(a["logits"], c["logits"])


@pytest.mark.slow
def test_overfits_a_dozen_frames():
    """60 Adam steps at 64×64 with ResNet-18; obstacle mIoU on the frames in eval mode with BN statistics
    recomputed over them. Uses logits_bn_relu=False: with the reference BN+ReLU head the same budget
    reaches only ≈0.1-0.3 here (the head learns much more slowly under CE), see the module report."""
    torch.manual_seed(0)
    data = synthetic_frames()
    model = build_model({"name": "inconseg", "encoder_depth": 18, "logits_bn_relu": False})
    assert overfit(model, data, steps=60, lr=3e-3) > 0.7  # chance (uniform guess) ≈ 0.06, all-background 0
