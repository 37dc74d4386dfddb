"""CLFT (baselines/clft.py): counts, depth input, shapes, code-vs-paper, loss, overfitting."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from conftest import param_count as _count
from conftest import simulator_frames
from test_potcrackseg import overfit_miou  # the same training loop

from baselines.clft import CLFT, ResidualConvUnit, depth_to_xyz, scale_intrinsics
from luseg.errors import LusegError
from luseg.models.registry import build_model

SMALL = {"name": "clft", "variant": "tiny", "vit_depth": 4, "resample_dim": 32}


def _batch(b: int, h: int, w: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "rgb": torch.rand(b, 3, h, w, generator=g),
        "depth": torch.rand(b, 1, h, w, generator=g) + 0.05,
        "label": torch.randint(0, 3, (b, h, w), generator=g),
    }


def test_paper_parameter_counts_per_module():
    # The paper model's counts (3 classes: head 332,035). Its ViT count includes timm's unused final norm and
    # 1000-class head, not built here: add them back to compare.
    with torch.device("meta"):
        base = CLFT(variant="base")
        large = CLFT(variant="large")
    for model, vit_total, reassemble in ((base, 86_859_496, 7_082_752), (large, 304_715_752, 11_015_936)):
        d = model.vit.embed_dim
        assert _count(model.vit) + 2 * d + d * 1000 + 1000 == vit_total
        assert _count(model.reassembles_RGB) == _count(model.reassembles_XYZ) == reassemble
        assert _count(model.fusions) == 14_161_920
        assert _count(model.head_segmentation) == 332_035
    assert base.hooks == (2, 5, 8, 11) and large.hooks == (5, 11, 17, 23)
    # Per-stage pieces (Base): Read 1,180,416; conv1 196,864; ConvT4 1,048,832; ConvT2 262,400; conv2/2 262,400.
    r = base.reassembles_RGB
    assert _count(r[0].read) == 1_180_416 and _count(r[0].resample.conv1) == 196_864
    assert [_count(r[i].resample.conv2) for i in (0, 1, 3)] == [1_048_832, 262_400, 262_400]
    assert not hasattr(r[2].resample, "conv2")  # s16: identity
    assert _count(base.fusions[0].res_conv_rgb) == 1_180_160


def test_depth_to_xyz_from_intrinsics():
    depth = torch.zeros(1, 1, 480, 640)
    depth[0, 0, 240, 320] = 2.0  # principal point
    depth[0, 0, 0, 0] = 4.0
    xyz = depth_to_xyz(depth, 320.0, 320.0, 320.0, 240.0)
    assert xyz[0, :, 240, 320].tolist() == [0.0, 0.0, 2.0]
    assert xyz[0, :, 0, 0].tolist() == pytest.approx([-4.0, -3.0, 4.0])  # (0-320)*4/320, (0-240)*4/320
    assert xyz[0, :, 100, 100].abs().sum() == 0  # no depth -> no point
    # Intrinsics follow a resize: the LESS camera at 480x640 -> 240x320 halves fx, fy and the centre.
    fx, fy, cx, cy = scale_intrinsics(320.0, 320.0, 320.0, 240.0, (480, 640), (240, 320))
    assert (fx, fy) == (160.0, 160.0) and (cx, cy) == pytest.approx((159.75, 119.75))


def test_depth_image_modes():
    depth = torch.tensor([[[[0.0, 0.5], [1.0, 0.25]]]])
    model = CLFT(**{k: v for k, v in SMALL.items() if k != "name"})
    rep = model.depth_image(depth)
    assert rep.shape == (1, 3, 2, 2)
    assert torch.equal(rep[0, 0], rep[0, 2])
    assert rep[0, :, 0, 0].abs().sum() == 0  # invalid stays 0 after standardisation
    assert rep[0, 0, 1, 0].item() == pytest.approx(1.0)  # (1 - 0.5) / 0.5
    xyz = CLFT(**{k: v for k, v in SMALL.items() if k != "name"}, depth_input="xyz").depth_image(depth)
    assert xyz[0, 2, 0, 1].item() == pytest.approx((0.5 - 0.18) / 0.27)  # Z standardised (DEPTH_NORMS)
    assert xyz[0, :, 0, 0].abs().sum() == 0
    with pytest.raises(LusegError, match="depth_input"):
        CLFT(variant="tiny", vit_depth=4, depth_input="disparity")


@pytest.mark.parametrize("size", [(288, 512), (480, 640)])
def test_every_intermediate_shape(size):
    h, w = size
    torch.manual_seed(0)
    model = build_model({**SMALL, "depth_input": "xyz"}).eval()
    with torch.no_grad():
        out = model.intermediates(_batch(1, h, w))
    gh, gw = h // 16, w // 16
    assert [tuple(t.shape) for t in out["tokens_rgb"]] == [(1, 1 + gh * gw, 192)] * 4
    assert [tuple(t.shape) for t in out["tokens_xyz"]] == [(1, 1 + gh * gw, 192)] * 4
    stages = [(1, 32, h // s, w // s) for s in (4, 8, 16, 32)]
    assert [tuple(t.shape) for t in out["reassemble_rgb"]] == stages
    assert [tuple(t.shape) for t in out["reassemble_xyz"]] == stages
    assert [tuple(t.shape) for t in out["fusion"]] == [(1, 32, h // s, w // s) for s in (2, 4, 8, 16)]
    assert tuple(out["logits"].shape) == (1, 3, h, w)
    assert torch.isfinite(out["logits"]).all()
    # Paper widths (Base: D = 768, 256-channel decoder) on the meta device.
    with torch.device("meta"):
        paper = CLFT(variant="base")
        meta = paper.intermediates({k: v.to("meta") for k, v in _batch(1, h, w).items()})
    assert tuple(meta["tokens_rgb"][0].shape) == (1, 1 + gh * gw, 768)
    assert [tuple(t.shape) for t in meta["fusion"]] == [(1, 256, h // s, w // s) for s in (2, 4, 8, 16)]
    assert tuple(meta["logits"].shape) == (1, 3, h, w)


def test_sizes_divisible_by_16_but_not_32():
    model = build_model(SMALL).eval()
    with torch.no_grad():
        out = model(_batch(1, 80, 112))  # token grid 5x7: the s32 maps are 2x3
    assert tuple(out["logits"].shape) == (1, 3, 80, 112)
    with pytest.raises(LusegError, match="divisible by 16"):
        model(_batch(1, 72, 96))


def test_as_described_uses_rgb_and_as_coded_ignores_it():
    torch.manual_seed(0)
    described = build_model(SMALL).eval()
    torch.manual_seed(0)
    coded = build_model({**SMALL, "as_coded": True}).eval()
    a, b = _batch(1, 64, 96, seed=1), _batch(1, 64, 96, seed=1)
    b["rgb"] = torch.rand_like(b["rgb"])
    with torch.no_grad():
        assert not torch.allclose(described(a)["logits"], described(b)["logits"])
        assert torch.equal(coded(a)["logits"], coded(b)["logits"])  # the public code never encodes RGB
    # Single-modality ablation: the depth-only mode ignores RGB too and runs only the XYZ branch.
    depth_only = build_model({**SMALL, "mode": "depth"}).eval()
    with torch.no_grad():
        inter = depth_only.intermediates(a)
        assert inter["tokens_rgb"] is None and inter["reassemble_rgb"] == [None] * 4
        assert torch.equal(depth_only(a)["logits"], depth_only(b)["logits"])


def test_residual_conv_unit_keeps_the_inplace_relu_skip():
    torch.manual_seed(0)
    rcu = ResidualConvUnit(4)
    x = torch.randn(1, 4, 5, 5)
    expected = rcu.conv2(F.relu(rcu.conv1(F.relu(x)))) + F.relu(x)
    assert torch.allclose(rcu(x), expected)


def test_weighted_loss_and_backward():
    torch.manual_seed(0)
    model = build_model(SMALL)
    batch = _batch(2, 64, 96)
    batch["label"][:, :16] = 255
    out = model(batch)
    terms = model.loss(out, batch)
    assert set(terms) == {"ce", "total"}
    logits, label = out["logits"], batch["label"]
    weights = torch.tensor([1.0, 4.0, 10.0])
    logp = F.log_softmax(logits, 1)
    keep = label != 255
    lab = label.clamp(max=2)
    nll = -logp.gather(1, lab[:, None])[:, 0]
    expected = (nll * weights[lab] * keep).sum() / (weights[lab] * keep).sum()  # weighted mean, as CLFT
    assert torch.allclose(terms["total"], expected, atol=1e-6)
    terms["total"].backward()
    grads = [p.grad for p in model.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)


@pytest.mark.slow
def test_overfits_a_dozen_simulator_frames():
    root = simulator_frames(12, (64, 96))
    torch.manual_seed(0)
    model = build_model({**SMALL, "resample_dim": 64})
    miou, chance = overfit_miou(model, root, steps=120, lr=1e-3)
    print(f"clft overfit: train mIoU {miou:.3f} (chance {chance:.3f})")
    # Measured 0.54 after 120 full-batch steps (the simulator's frames vary between its versions);
    # a uniformly random prediction scores ~0.04.
    assert miou > 0.35 and miou > 4 * chance
