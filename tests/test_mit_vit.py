"""The shared MiT and ViT encoders (luseg/nn/mit.py, luseg/nn/vit.py)."""

from __future__ import annotations

import math

import pytest
import torch
from conftest import param_count as _count

from luseg.errors import LusegError
from luseg.nn.mit import MIT_VARIANTS, build_mit, linear_drop_path_rates
from luseg.nn.vit import build_vit, default_hooks, resample_pos_embed


def _meta(builder, *args, **kwargs):
    with torch.device("meta"):
        return builder(*args, **kwargs)


# ---- MiT -------------------------------------------------------------------------------------------------
def test_mit_parameter_counts_match_spec():
    # The reference's backbone parameters of both PotCrackSeg streams together, B2 48,392,576; B4 121,685,376.
    assert 2 * _count(_meta(build_mit, "b2")) == 48_392_576
    assert 2 * _count(_meta(build_mit, "b4")) == 121_685_376
    # "All 332 encoder tensors of an MiT-B2 checkpoint" — the same tensor set as the SegFormer file.
    assert len(_meta(build_mit, "b2").state_dict()) == 332


def test_mit_names_follow_segformer_checkpoints():
    keys = set(_meta(build_mit, "b0").state_dict())
    for key in (
        "patch_embed1.proj.weight",
        "patch_embed4.norm.bias",
        "block1.0.attn.q.weight",
        "block1.0.attn.kv.weight",
        "block1.0.attn.sr.weight",
        "block1.0.attn.norm.weight",
        "block2.1.mlp.dwconv.dwconv.weight",
        "block4.1.mlp.fc2.bias",
        "norm4.weight",
    ):
        assert key in keys, key
    # sr ratio 1 in stage 4: no reduction conv there.
    assert not any(k.startswith("block4.0.attn.sr") for k in keys)


@pytest.mark.parametrize("size", [(288, 512), (480, 640)])
def test_mit_stage_shapes(size):
    h, w = size
    model = build_mit("b0").eval()
    with torch.no_grad():
        feats = model(torch.rand(1, 3, h, w))
    dims = MIT_VARIANTS["b0"].embed_dims
    assert [tuple(f.shape) for f in feats] == [(1, c, h // s, w // s) for c, s in zip(dims, (4, 8, 16, 32))]
    assert all(torch.isfinite(f).all() for f in feats)
    # Paper widths (B2) cheaply, on the meta device.
    feats = _meta(build_mit, "b2")(torch.empty(1, 3, h, w, device="meta"))
    assert [tuple(f.shape[1:]) for f in feats] == [
        (64, h // 4, w // 4),
        (128, h // 8, w // 8),
        (320, h // 16, w // 16),
        (512, h // 32, w // 32),
    ]


def test_mit_drop_path_and_init():
    rates = linear_drop_path_rates((3, 4, 6, 3), 0.1)
    assert [len(r) for r in rates] == [3, 4, 6, 3]
    assert rates[0][0] == 0.0 and rates[3][-1] == pytest.approx(0.1)
    assert rates[2][0] == pytest.approx(0.1 * 7 / 15)
    model = build_mit("b0", drop_path_rate=0.1)
    assert model.block4[1].drop_path.p == pytest.approx(0.1)
    # conv normal(0, sqrt(2 / fan_out)): patch_embed1 fan_out = 7*7*32.
    std = model.patch_embed1.proj.weight.std().item()
    assert std == pytest.approx(math.sqrt(2.0 / (49 * 32)), rel=0.1)
    assert model.block1[0].attn.q.bias.abs().max().item() == 0.0


def test_mit_overrides_and_errors():
    model = build_mit("b0", embed_dims=[8, 16, 24, 32], depths=[1, 1, 1, 1], num_heads=[1, 2, 3, 4])
    feats = model(torch.rand(1, 3, 64, 64))
    assert [f.shape[1] for f in feats] == [8, 16, 24, 32]
    with pytest.raises(LusegError, match="unknown MiT variant"):
        build_mit("b9")
    with pytest.raises(LusegError, match="unknown override"):
        build_mit("b0", widths=[1, 2, 3, 4])


def test_mit_loads_a_local_checkpoint(tmp_path):
    src = build_mit("tiny")
    state = dict(src.state_dict())
    state["head.weight"] = torch.zeros(1000, 128)  # classifier of the ImageNet file, dropped on load
    path = tmp_path / "mit_tiny.pth"
    torch.save({"state_dict": state}, path)
    dst = build_mit("tiny", pretrained=path)
    for key, value in src.state_dict().items():
        assert torch.equal(dst.state_dict()[key], value), key
    # A 1-channel stem takes the channel mean of the 3-channel kernel.
    one = build_mit("tiny", in_chans=1, pretrained=path)
    expected = src.patch_embed1.proj.weight.mean(dim=1, keepdim=True)
    assert torch.allclose(one.patch_embed1.proj.weight, expected)
    with pytest.raises(LusegError, match="not found"):
        build_mit("tiny", pretrained=tmp_path / "missing.pth")
    with pytest.raises(LusegError, match="does not match"):
        build_mit("b0", pretrained=path)
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(LusegError, match="cannot read"):
        build_mit("tiny", pretrained=bad)


# ---- ViT -------------------------------------------------------------------------------------------------
def test_vit_parameter_counts_match_spec():
    # The published counts are timm's model incl. the unused final norm (2D) and 1000-class head (D·1000 + 1000),
    # which are not built here.
    for variant, expected in (("base", 86_859_496), ("large", 304_715_752)):
        model = _meta(build_vit, variant, img_size=384)
        d = model.embed_dim
        assert _count(model) + 2 * d + d * 1000 + 1000 == expected, variant
    assert _meta(build_vit, "tiny").embed_dim == 192 and _meta(build_vit, "small").embed_dim == 384


def test_vit_default_hooks():
    assert default_hooks(12) == (2, 5, 8, 11)
    assert default_hooks(24) == (5, 11, 17, 23)
    assert default_hooks(4) == (0, 1, 2, 3)
    with pytest.raises(LusegError):
        default_hooks(3)


def test_pos_embed_interpolation_non_square():
    torch.manual_seed(0)
    d = 8
    # A smooth field on a 14x14 grid (224 / 16): bicubic resampling to 18x32 (288x512) keeps its values.
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 14), torch.linspace(0, 1, 14), indexing="ij")
    field = torch.stack([yy + 2 * xx] * d, dim=-1).reshape(1, 196, d)
    cls = torch.randn(1, 1, d)
    pos = torch.cat([cls, field], dim=1)
    out = resample_pos_embed(pos, (14, 14), (18, 32))
    assert out.shape == (1, 1 + 18 * 32, d)
    assert torch.equal(out[:, :1], cls)  # cls entry untouched
    grid = out[0, 1:].reshape(18, 32, d)
    assert grid[0, 0, 0].item() == pytest.approx(0.0, abs=0.02)  # corners keep the field's values
    assert grid[-1, -1, 0].item() == pytest.approx(3.0, abs=0.02)
    assert grid[9, :, 0].diff().gt(0).all()  # still increasing along x
    # Same grid: the stored embedding itself, unchanged.
    assert resample_pos_embed(pos, (14, 14), (14, 14)) is pos


def test_vit_forward_any_size_divisible_by_16():
    model = build_vit("tiny", img_size=224, depth=4).eval()
    x = torch.rand(1, 3, 288, 512)
    with torch.no_grad():
        tokens, grid = model.forward_tokens(x, (0, 1, 2, 3))
    assert grid == (18, 32)
    assert [tuple(t.shape) for t in tokens] == [(1, 1 + 18 * 32, 192)] * 4
    # The hooks are raw block outputs: rerun the blocks by hand.
    with torch.no_grad():
        t = model.patch_embed(x)
        t = torch.cat([model.cls_token, t], dim=1) + model.pos_embed_for((18, 32))
        for i, block in enumerate(model.blocks):
            t = block(t)
            assert torch.allclose(t, tokens[i], atol=1e-5)
    # At the stored grid (224 -> 14x14) the stored embedding is used as is.
    assert model.pos_embed_for((14, 14)) is model.pos_embed
    with pytest.raises(LusegError, match="divisible"):
        model.forward_tokens(torch.rand(1, 3, 100, 128), (0,))


def test_vit_loads_timm_style_state_dict(tmp_path):
    src = build_vit("tiny", img_size=224, depth=4)
    state = dict(src.state_dict())
    state["norm.weight"] = torch.ones(192)  # final norm and classifier: present in timm files, dropped
    state["head.weight"] = torch.zeros(1000, 192)
    state["blocks.4.norm1.weight"] = torch.ones(192)  # a deeper block than this model keeps: dropped
    path = tmp_path / "vit_tiny.pth"
    torch.save(state, path)
    same = build_vit("tiny", img_size=224, depth=4, pretrained=path)
    assert torch.equal(same.pos_embed, src.pos_embed)
    assert torch.equal(same.blocks[3].mlp.fc2.weight, src.blocks[3].mlp.fc2.weight)
    # A 384-grid model resamples the 14x14 checkpoint embedding once at load time.
    big = build_vit("tiny", img_size=384, depth=4, pretrained=path)
    assert big.pos_embed.shape == (1, 1 + 24 * 24, 192)
    assert torch.allclose(big.pos_embed, resample_pos_embed(src.pos_embed, (14, 14), (24, 24)))
    with pytest.raises(LusegError, match="not found"):
        build_vit("tiny", pretrained=tmp_path / "none.pth")
    with pytest.raises(LusegError, match="does not match"):
        build_vit("small", img_size=224, depth=4, pretrained=path)
