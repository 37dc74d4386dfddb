"""PotCrackSeg (baselines/potcrackseg.py): targets, shapes, counts, loss, overfitting."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from conftest import param_count as _count
from conftest import simulator_frames
from torch.utils.flop_counter import FlopCounterMode

from baselines.potcrackseg import OUTPUT_KEYS, PotCrackSeg, complement_target, potcrackseg_drop_path_rates
from luseg.data import LunarSeg, collate
from luseg.errors import LusegError
from luseg.metrics import ConfusionMatrix
from luseg.models.registry import build_model


def overfit_miou(model: torch.nn.Module, root: Path, steps: int, lr: float) -> tuple[float, float]:
    """Full-batch AdamW on every frame under `root` (read through luseg.data); returns the train obstacle
    mIoU after training and that of a uniformly random prediction (chance), both via ConfusionMatrix."""
    data = LunarSeg(root, "all")
    batch = collate([data[i] for i in range(len(data))])
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.0)
    model.train()
    for _ in range(steps):
        loss = model.loss(model(batch), batch)["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        pred = model(batch)["logits"].argmax(1)
    trained = ConfusionMatrix(num_classes=3, ignore_index=255).update(pred, batch["label"])
    noise = torch.randint(0, 3, batch["label"].shape, generator=torch.Generator().manual_seed(0))
    chance = ConfusionMatrix(num_classes=3, ignore_index=255).update(noise, batch["label"])
    return trained.compute()["mIoU"], chance.compute()["mIoU"]


def _batch(b: int, h: int, w: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {
        "rgb": torch.rand(b, 3, h, w, generator=g),
        "depth": torch.rand(b, 1, h, w, generator=g),
        "label": torch.randint(0, 3, (b, h, w), generator=g),
    }


# ---- targets ---------------------------------------------------------------------------------------------
def test_complement_target_on_hand_built_predictions():
    # Branch argmax per pixel (1x2x3 map), built from one-hot logits.
    argmax = torch.tensor([[[0, 1, 2], [2, 2, 0]]])
    logits = torch.nn.functional.one_hot(argmax, 3).permute(0, 3, 1, 2).float() * 5.0
    label = torch.tensor([[[0, 2, 2], [1, 255, 0]]])
    target = complement_target(logits, label)
    # wrong at (0,1) -> label 2; wrong at (1,0) -> label 1; 255 never equals an argmax -> stays 255;
    # right elsewhere -> 0.
    assert target.tolist() == [[[0, 2, 0], [1, 255, 0]]]
    assert target.dtype == torch.int64
    # A wrong background prediction on an obstacle keeps the obstacle; a wrong obstacle on background is 0.
    wrong_bg = complement_target(logits, torch.tensor([[[1, 1, 1], [0, 0, 2]]]))
    assert wrong_bg.tolist() == [[[1, 0, 1], [0, 0, 2]]]
    # No gradient path through the target.
    leaf = logits.clone().requires_grad_(True)
    assert not complement_target(leaf, label).requires_grad


# ---- structure -------------------------------------------------------------------------------------------
def test_paper_b2_parameter_counts_per_module():
    with torch.device("meta"):
        model = PotCrackSeg(backbone="b2")
    head = model.decode_head
    # The reference's counts.
    assert _count(model.encoder_rgb) + _count(model.encoder_depth) == 48_392_576
    assert _count(head) == 4_209_386
    assert _count(head.head_rgb.linear_c) + _count(head.head_depth.linear_c) == 1_052_672
    fuse = _count(head.head_rgb.linear_fuse) + _count(head.head_depth.linear_fuse) + _count(head.trunk)
    assert fuse == 3_150_336
    assert _count(head.head_rgb.linear_pred) + _count(head.head_depth.linear_pred) == 3_078
    assert _count(head.drc) == 3_300
    assert _count(model.vote) == 165
    with torch.device("meta"):
        b4 = PotCrackSeg(backbone="b4")
    assert _count(b4.encoder_rgb) + _count(b4.encoder_depth) == 121_685_376


@pytest.mark.parametrize(("backbone", "gflops"), [("b0", 65.5), ("b2", 102.2)])
def test_gflops_match_spec(backbone, gflops):
    # The reference's GFLOPs (2 per MAC) of one 1×(3+1)×288×512 forward, counted on the meta device.
    with torch.device("meta"):
        model = PotCrackSeg(backbone=backbone).eval()
        batch = {k: v.to("meta") for k, v in _batch(1, 288, 512).items()}
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model(batch)
    assert counter.get_total_flops() / 1e9 == pytest.approx(gflops, abs=0.05)


def test_drop_path_quirk_and_head_init():
    # The reference's MiT-B2 rates: stage 2 constant, RGB 0.02, depth 0.0267.
    rgb = potcrackseg_drop_path_rates((3, 4, 6, 3), 0.1, "rgb")
    depth = potcrackseg_drop_path_rates((3, 4, 6, 3), 0.1, "depth")
    assert rgb[0] == pytest.approx([0.0, 0.1 / 15, 0.2 / 15])
    assert rgb[1] == pytest.approx([0.02] * 4) and depth[1] == pytest.approx([0.1 * 4 / 15] * 4)
    assert rgb[2] == pytest.approx([0.1 * i / 15 for i in range(7, 13)]) and rgb[3][-1] == pytest.approx(0.1)
    torch.manual_seed(0)
    model = PotCrackSeg(backbone="tiny", embed_dim=512)
    assert [b.drop_path.p for b in model.encoder_depth.block2] == pytest.approx([0.1 * 2 / 3])
    bns = [m for m in model.decode_head.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert len(bns) == 5 and all(bn.eps == 1e-3 and bn.momentum == 0.1 for bn in bns)
    # Kaiming normal fan_in / ReLU gain on the head convs: std sqrt(2 / fan_in).
    w = model.decode_head.trunk[0].weight
    assert w.std().item() == pytest.approx(math.sqrt(2.0 / 2048), rel=0.05)
    # The voting conv keeps PyTorch's default (kaiming-uniform a=sqrt(5): bound 1/sqrt(fan_in)).
    assert model.vote.weight.abs().max().item() <= 1 / math.sqrt(6 * 9)


@pytest.mark.parametrize("size", [(288, 512), (480, 640)])
def test_every_output_shape(size):
    h, w = size
    torch.manual_seed(0)
    model = build_model({"name": "potcrackseg", "backbone": "tiny", "embed_dim": 32}).eval()
    with torch.no_grad():
        feats = model.encoder_rgb(torch.rand(1, 3, h, w))
        out = model(_batch(1, h, w))
    assert [tuple(f.shape[-2:]) for f in feats] == [(h // s, w // s) for s in (4, 8, 16, 32)]
    q = (h // 4, w // 4)
    expected = {
        "p_rgb": (1, 3, *q),
        "comp_rgb": (1, 3, *q),
        "fus_rgb": (1, 3, h, w),
        "p_depth": (1, 3, *q),
        "comp_depth": (1, 3, *q),
        "fus_depth": (1, 3, h, w),
        "trunk": (1, 32, *q),
        "logits": (1, 3, h, w),
    }
    assert set(OUTPUT_KEYS) <= set(out)
    assert {k: tuple(v.shape) for k, v in out.items()} == expected
    # Paper widths (B2, E = 512) on the meta device: the fusion trunk F is 512@1/4.
    with torch.device("meta"):
        paper = PotCrackSeg(backbone="b2")
        meta = paper({k: v.to("meta") for k, v in _batch(1, h, w).items()})
    assert tuple(meta["trunk"].shape) == (1, 512, *q)
    assert tuple(meta["logits"].shape) == (1, 3, h, w)


@pytest.mark.parametrize("size", [(64, 96), (72, 100)])
def test_inference_form_computes_the_same_outputs(size):
    """FusedDecoderHead (the fast path's decoder) equals DecoderHead in float64 on every output, BatchNorms
    unfolded with non-trivial statistics, also where the stage grids do not divide the 1/4 grid evenly."""
    torch.manual_seed(0)
    model = build_model({"name": "potcrackseg", "backbone": "tiny", "embed_dim": 32}).double()
    for bn in (m for m in model.modules() if isinstance(m, torch.nn.BatchNorm2d)):
        bn.running_mean.normal_()
        bn.running_var.uniform_(0.5, 2.0)
        bn.weight.data.normal_()
        bn.bias.data.normal_()
    model.eval()
    batch = {k: v.double() if v.is_floating_point() else v for k, v in _batch(2, *size).items()}
    with torch.no_grad():
        ref = model(batch)
        model.decode_head = model.decode_head.inference_form()
        out = model(batch)
    assert set(out) == set(ref)
    for key in ref:
        assert out[key].shape == ref[key].shape
        assert float((out[key] - ref[key]).abs().max() / ref[key].abs().max()) < 1e-12, key
    with pytest.raises(LusegError, match="inference form"):
        model.train()(batch)


def test_forward_backward_and_loss_terms():
    torch.manual_seed(0)
    model = build_model({"name": "potcrackseg", "backbone": "tiny", "embed_dim": 32})
    batch = _batch(2, 64, 96)
    batch["label"][:, :8] = 255  # an ignored band
    out = model(batch)
    terms = model.loss(out, batch)
    assert set(terms) == {"main", "p_rgb", "comp_rgb", "p_depth", "comp_depth", "aux", "total"}
    aux = terms["p_rgb"] + terms["comp_rgb"] + terms["p_depth"] + terms["comp_depth"]
    assert torch.allclose(terms["aux"], aux)
    assert torch.allclose(terms["total"], 0.5 * aux + terms["main"])
    assert all(torch.isfinite(v) for v in terms.values())
    terms["total"].backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    # Every branch is trained: the depth encoder and the DRC receive gradient.
    assert model.encoder_depth.patch_embed1.proj.weight.grad.abs().sum() > 0
    assert model.decode_head.drc.depth.missing.weight.grad.abs().sum() > 0


@pytest.mark.slow
def test_overfits_a_dozen_simulator_frames():
    root = simulator_frames(12, (64, 96))
    torch.manual_seed(0)
    model = build_model({"name": "potcrackseg", "backbone": "tiny", "embed_dim": 32})
    miou, chance = overfit_miou(model, root, steps=160, lr=5e-3)
    print(f"potcrackseg overfit: train mIoU {miou:.3f} (chance {chance:.3f})")
    # Measured 0.48-0.60 after 160 full-batch steps (the simulator's frames vary between its versions);
    # a uniformly random prediction scores ~0.04.
    assert miou > 0.35 and miou > 4 * chance
