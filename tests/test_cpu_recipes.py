"""The switches of the cpu recipes: each one off reproduces the reference, each one on does what
its docstring says; the profile's recipe, per-row sweep seeds and the terrain bootstrap of the tables."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from luseg.bootstrap import bootstrap_miou, group_sums, paired_bootstrap_difference, terrain_of
from luseg.config import resolve
from luseg.data.depth import normalise
from luseg.errors import LusegError
from luseg.losses import cross_entropy, lovasz_softmax, segmentation_loss
from luseg.models.luseg import load_teacher
from luseg.models.registry import build_model
from luseg.nn.blocks import UpBlock
from luseg.nn.resnet import build_resnet, out_channels

SMALL = {"encoder_depth": 18, "num_classes": 3}


def test_inverse_depth_keeps_the_near_field_and_puts_the_sky_at_zero():
    mm = np.array([[0, 500, 1000, 2000, 10000, 65535]], np.uint16)  # 0 = sky
    d = normalise(mm, "inverse", scale_m=0.001, max_range_m=65.535, near_m=1.0)
    np.testing.assert_allclose(d, [[0.0, 1.0, 1.0, 0.5, 0.1, 1 / 65.535]], rtol=1e-6)
    # `metric` squashes the 2-10 m band into a few hundredths; inverse spreads it over [0.1, 0.5].
    m = normalise(mm, "metric", scale_m=0.001, max_range_m=65.535)
    assert m[0, 4] - m[0, 3] < 0.13 < d[0, 3] - d[0, 4]
    with pytest.raises(LusegError, match="near_m"):
        normalise(mm, "inverse", scale_m=0.001, max_range_m=65.535, near_m=0.0)


def test_icnr_starts_the_stride_2_kernel_as_nearest_upsampling():
    torch.manual_seed(0)
    block = UpBlock(32, 3, bn_relu_out=False, bias=True, icnr=True)
    w = block.transconv.weight
    assert torch.equal(w, w[:, :, :1, :1].expand_as(w)) and torch.count_nonzero(block.transconv.bias) == 0
    x = torch.randn(2, 16, 5, 7)
    y = block.transconv(x)
    # Equal taps: each 2x2 output cell repeats one 1x1 conv of its input pixel, so no checkerboard.
    torch.testing.assert_close(
        y, torch.repeat_interleave(torch.repeat_interleave(y[:, :, ::2, ::2], 2, 2), 2, 3)
    )
    assert UpBlock(32, 3, bn_relu_out=False).transconv.bias is None  # the reference head has no bias


def test_half_width_resnet_and_its_teacher(tmp_path):
    assert out_channels(18, 0.5) == [32, 32, 64, 128, 256] and out_channels(18) == [64, 64, 128, 256, 512]
    taps = build_resnet(18, 1, width=0.5).forward_features(torch.randn(1, 1, 64, 64))
    assert [t.shape[1] for t in taps] == out_channels(18, 0.5)
    with pytest.raises(LusegError, match="width"):
        build_resnet(18, 3, pretrained=tmp_path / "r.pth", width=0.5)
    opts = {"encoder_width": 0.5, "stem_skip_width": 16, "head_bias": True, "logits_bn_relu": False}
    stage1 = build_model({"name": "luseg_rgb", **SMALL, **opts})
    path = tmp_path / "teacher.pt"
    torch.save(stage1.state_dict(), path)
    teacher = load_teacher(path, 18, 3)  # width, stem skip and head read back from the keys and shapes
    assert teacher.state_dict().keys() == stage1.state_dict().keys()
    stage2 = build_model({"name": "luseg", **SMALL, **opts, "teacher_checkpoint": str(path)})
    batch = {
        "rgb": torch.rand(2, 3, 64, 96),
        "depth": torch.rand(2, 1, 64, 96),
        "label": torch.randint(0, 3, (2, 64, 96)),
    }
    out = stage2.train()(batch)
    assert out["logits"].shape == (2, 3, 64, 96) and out["feat_teacher"].shape == out["feat_depth"].shape


def test_loss_composition_switch():
    torch.manual_seed(0)
    logits, labels = torch.randn(2, 3, 16, 16), torch.randint(0, 3, (2, 16, 16))
    probs = logits.softmax(1)
    w = [1.0, 2.0, 4.0]
    both = segmentation_loss(logits, labels, lovasz_weight=0.5, ce_weight=2.0, class_weights=w)
    want = 0.5 * lovasz_softmax(probs, labels) + 2.0 * cross_entropy(logits, labels, weight=torch.tensor(w))
    torch.testing.assert_close(both["seg"], want)
    assert set(segmentation_loss(logits, labels, lovasz_weight=1.0, ce_weight=0.0)) == {"seg", "lovasz"}
    # The reference LuSeg loss is Lovász alone: the default of every LuSeg network.
    model = build_model({"name": "luseg_rgb", **SMALL})
    batch = {"rgb": torch.rand(2, 3, 64, 64), "label": torch.randint(0, 3, (2, 64, 64))}
    terms = model.loss(model(batch), batch)
    assert set(terms) == {"total", "lovasz"} and torch.equal(terms["total"], terms["lovasz"])
    with pytest.raises(LusegError, match="unknown option"):
        build_model({"name": "luseg_rgb", **SMALL, "lovasz_wieght": 1.0})
    for name in ("inconseg", "potcrackseg", "clft"):  # baselines: + Lovász on the final map when asked
        small = {"inconseg": SMALL, "potcrackseg": {"backbone": "tiny", "embed_dim": 32},
                 "clft": {"variant": "tiny", "vit_depth": 4, "resample_dim": 32}}[name]  # fmt: skip
        net = build_model({"name": name, **small, "lovasz_weight": 1.0}).train()
        batch = {"rgb": torch.rand(2, 3, 64, 64), "depth": torch.rand(2, 1, 64, 64),
                 "label": torch.randint(0, 3, (2, 64, 64))}  # fmt: skip
        total = net.loss(net(batch), batch)["total"]
        assert torch.isfinite(total)
        total.backward()


def test_cpu_profile_trains_with_the_cpu_recipes_and_paper_with_the_reference():
    cpu = resolve("luseg", "cpu")
    assert (
        cpu["recipe"] == "cpu" and cpu["data"]["size"] == [96, 128] and cpu["data"]["depth_mode"] == "inverse"
    )
    assert cpu["model"]["encoder_width"] == 0.5 and cpu["train"]["optimizer"]["name"] == "adamw"
    paper = resolve("luseg", "paper")
    assert paper["recipe"] == "reference" and paper["data"]["depth_mode"] == "max"
    assert "encoder_width" not in paper["model"] and paper["train"]["optimizer"]["name"] == "sgd"
    assert resolve("luseg", "cpu", "reference")["recipe"] == "reference"  # a named recipe still wins
    for model in ("luseg_rgb", "luseg_depth", "inconseg", "potcrackseg", "clft", "luseg_gated"):
        assert resolve(model, "cpu")["recipe"] == "cpu"


def test_terrain_bootstrap_resamples_trajectories_together():
    assert terrain_of("HF_t0007_f0012") == "HF_t0007" and terrain_of("left000164") == "left000164"
    rng = np.random.default_rng(0)
    names = [f"LR_t{t:04d}_f{f:04d}" for t in range(6) for f in range(10)]
    mats = rng.integers(0, 50, size=(60, 3, 3))
    groups, keys = group_sums(mats, names)
    assert groups.shape == (6, 3, 3) and keys[0] == "LR_t0000" and np.array_equal(groups.sum(0), mats.sum(0))
    boot = bootstrap_miou(groups, n_boot=200, seed=0)
    assert boot["n_images"] == 6 and boot["low"] <= boot["point"] <= boot["high"]


def test_paired_difference_is_zero_for_identical_rows_and_signed_otherwise():
    rng = np.random.default_rng(1)
    a = rng.integers(1, 100, size=(8, 3, 3))
    same = paired_bootstrap_difference([(a, a), (a, a)], n_boot=100)
    assert same["point"] == 0 and same["low"] == 0 and same["high"] == 0
    better = a.copy()
    better[:, 1, 1] += 50  # more true craters: a higher mIoU on every terrain
    diff = paired_bootstrap_difference([(better, a)], n_boot=200)
    assert diff["point"] > 0 and 0 < diff["low"] <= diff["high"] and diff["per_seed"] == [diff["point"]]
