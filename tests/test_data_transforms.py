"""Joint augmentation: off by default, applied identically to rgb/depth/label, deterministic."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from dataset_files import file_of, make_dataset, write_png

from luseg.data import Augment, LunarSeg, augment_rng
from luseg.errors import LusegError

FULL = {"hflip": 0.5, "scale": [0.6, 1.5], "crop": True, "brightness": 0.3, "contrast": 0.3}


def blocky_dataset(root, h=32, w=48):
    """Large class blocks where rgb, depth and label all encode the same class (checks joint geometry)."""
    make_dataset(root, splits={"train": ["a"], "validation": [], "test": []}, size=(h, w))
    ys, xs = np.mgrid[0:h, 0:w]
    label = ((xs // 8 + ys // 8) % 3).astype(np.uint8)
    label[: h // 4, : w // 4] = 0  # an asymmetric corner so a flip is visible
    label[: h // 4, -w // 4 :] = 2
    depth = (1000 * (label.astype(np.uint16) + 1)).astype(np.uint16)  # 1000/2000/3000 mm
    rgb = np.stack([label * 100, np.full_like(label, 50), 255 - label * 100], axis=-1).astype(np.uint8)
    for kind, image in (("rgb", rgb), ("depth", depth), ("label", label)):
        write_png(file_of(root, "lunarseg", kind, "a"), image)
    return root


def test_augment_off_by_default(tmp_path):
    root = blocky_dataset(tmp_path)
    plain = LunarSeg(root, "train")
    assert plain.augment is None and Augment.from_config(None) is None and Augment.from_config({}) is None
    a, b = plain[0], plain[0]
    plain.set_epoch(5)
    c = plain[0]
    for key in ("rgb", "depth", "label"):
        assert torch.equal(a[key], b[key]) and torch.equal(a[key], c[key])


def test_hflip_moves_rgb_depth_and_label_together(tmp_path):
    root = blocky_dataset(tmp_path)
    plain = LunarSeg(root, "train")[0]
    flipped = LunarSeg(root, "train", augment={"hflip": 1.0})[0]
    for key in ("rgb", "depth", "label"):
        assert torch.equal(flipped[key], plain[key].flip(-1))
    assert not torch.equal(flipped["label"], plain["label"])


@pytest.mark.parametrize("epoch", range(6))
def test_scale_crop_is_joint(tmp_path, epoch):
    root = blocky_dataset(tmp_path)
    ds = LunarSeg(root, "train", augment={"hflip": 0.5, "scale": [0.6, 1.6], "crop": True}, seed=1)
    ds.set_epoch(epoch)
    item = ds[0]
    label, depth, rgb = item["label"], item["depth"][0], item["rgb"]
    assert label.shape == (32, 48) and depth.shape == (32, 48) and rgb.shape == (3, 32, 48)
    valid = label != 255
    # depth (nearest) encodes the class exactly: (label+1)/3 of the per-image maximum (3000 mm)
    assert torch.allclose(depth[valid], (label[valid] + 1).float() / 3)
    assert bool((depth[~valid] == 0).all())  # zoom-out padding: no depth where the label is ignore
    # rgb (bilinear / area) encodes it too, away from block borders
    from_rgb = torch.round(rgb[0] * 255 / 100).long()
    assert (from_rgb[valid] == label[valid]).float().mean() > 0.8


def test_zoom_out_pads_with_ignore_and_zoom_in_does_not(tmp_path):
    root = blocky_dataset(tmp_path)
    out = LunarSeg(root, "train", augment={"scale": [0.5, 0.5]})[0]
    inn = LunarSeg(root, "train", augment={"scale": [2.0, 2.0]})[0]
    assert (out["label"] == 255).float().mean() == pytest.approx(0.75, abs=0.02)
    assert float(out["rgb"][:, out["label"] == 255].abs().max()) == 0.0
    assert not (inn["label"] == 255).any()  # zoom-in stays inside the image: no padding


def test_photometric_touches_rgb_only(tmp_path):
    root = blocky_dataset(tmp_path)
    plain = LunarSeg(root, "train")[0]
    jit = LunarSeg(root, "train", augment={"brightness": 0.5, "contrast": 0.5})[0]
    assert torch.equal(jit["depth"], plain["depth"]) and torch.equal(jit["label"], plain["label"])
    assert not torch.equal(jit["rgb"], plain["rgb"])
    assert float(jit["rgb"].min()) >= 0 and float(jit["rgb"].max()) <= 1


def test_augmentation_is_deterministic_per_seed_epoch_index(tmp_path):
    root = blocky_dataset(tmp_path)
    a = LunarSeg(root, "train", augment=FULL, seed=7)
    b = LunarSeg(root, "train", augment=FULL, seed=7)
    a.set_epoch(3)
    b.set_epoch(3)
    assert all(torch.equal(a[0][k], b[0][k]) for k in ("rgb", "depth", "label"))
    outs = []
    for epoch in range(4):
        a.set_epoch(epoch)
        outs.append(a[0]["rgb"])
    assert len({o.sum().item() for o in outs}) == 4  # every epoch draws new parameters
    r1, r2 = augment_rng(7, 3, 0), augment_rng(7, 3, 0)
    assert r1.random() == r2.random() and augment_rng(7, 3, 1).random() != augment_rng(7, 3, 0).random()


def test_augment_config_errors():
    with pytest.raises(LusegError, match="unknown key"):
        Augment.from_config({"rotate": 10})
    with pytest.raises(LusegError, match="scale"):
        Augment.from_config({"scale": [1.5, 0.5]})
    with pytest.raises(LusegError, match="hflip"):
        Augment.from_config({"hflip": 2})
    with pytest.raises(LusegError, match="crop"):
        Augment.from_config({"crop": "yes"})
    assert Augment.from_config(FULL) == Augment(0.5, (0.6, 1.5), True, 0.3, 0.3)
