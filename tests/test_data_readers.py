"""LunarSeg / NPO readers on real PNG files: item contract, resize rules, depth modes, scene tags."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from dataset_files import H, W, file_of, make_dataset, sample_arrays, write_png

from luseg.data import NPO, LunarSeg, build_dataset, check_item
from luseg.data.lunarseg import splits_of
from luseg.errors import DatasetError, LusegError


@pytest.mark.parametrize("layout", ["lunarseg", "npo"])
def test_item_contract_and_exact_values(tmp_path, layout):
    root = make_dataset(tmp_path, layout)
    cls = LunarSeg if layout == "lunarseg" else NPO
    ds = cls(root, "train")
    assert len(ds) == 3 and ds.names == ["a", "b", "c"] and ds.scenes == ["", "", ""]
    item = ds[1]
    check_item(item)
    rgb, depth, label = sample_arrays(1)
    assert item["name"] == "b" and item["scene"] == "" and item["dataset"] == layout
    assert (
        item["rgb"].shape == (3, H, W) and item["depth"].shape == (1, H, W) and item["label"].shape == (H, W)
    )
    np.testing.assert_array_equal(item["rgb"].numpy(), rgb.transpose(2, 0, 1).astype(np.float32) / 255)
    np.testing.assert_allclose(item["depth"][0].numpy(), depth / depth.max(), rtol=1e-6)
    np.testing.assert_array_equal(item["label"].numpy(), label.astype(np.int64))
    assert int(item["label"][0, 0]) == 255  # ignore pixels pass through


def test_rgb_channel_order_is_rgb(tmp_path):
    root = make_dataset(tmp_path)
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[..., 0] = 200  # pure red
    write_png(file_of(root, "lunarseg", "rgb", "a"), rgb)
    item = LunarSeg(root, "train")[0]
    assert item["rgb"][0].mean() == pytest.approx(200 / 255) and float(item["rgb"][1:].abs().max()) == 0


def test_resize_rules(tmp_path):
    root = make_dataset(tmp_path, size=(24, 32))
    rgb, depth, label = sample_arrays(0, (24, 32))
    down = LunarSeg(root, "train", size=(12, 16))[0]
    up = LunarSeg(root, "train", size=(36, 48))[0]
    rgbf = rgb.astype(np.float32) / 255
    area = cv2.resize(rgbf, (16, 12), interpolation=cv2.INTER_AREA)
    linear = cv2.resize(rgbf, (48, 36), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(down["rgb"].numpy().transpose(1, 2, 0), area, atol=1e-6)
    np.testing.assert_allclose(up["rgb"].numpy().transpose(1, 2, 0), linear, atol=1e-6)
    # Down-sampling by 2 with AREA is the 2x2 block mean, which bilinear would not give.
    np.testing.assert_allclose(down["rgb"][:, 0, 0].numpy(), rgbf[:2, :2].mean(axis=(0, 1)), atol=1e-6)
    for item, size in ((down, (12, 16)), (up, (36, 48))):
        near_label = cv2.resize(label, size[::-1], interpolation=cv2.INTER_NEAREST_EXACT)
        np.testing.assert_array_equal(item["label"].numpy(), near_label)
        # Nearest: every output depth / label value exists in the source (nothing blended).
        assert set(np.unique(item["label"].numpy())) <= set(np.unique(label))
        src_depths = set((depth / depth.max()).astype(np.float32).ravel().tolist())
        assert set(item["depth"].numpy().ravel().tolist()) <= src_depths
    assert down["label"].shape == (12, 16) and up["depth"].shape == (1, 36, 48)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_depth_modes_8_and_16_bit(tmp_path, dtype):
    root = make_dataset(tmp_path, depth_dtype=dtype)
    _, depth, _ = sample_arrays(0, depth_dtype=dtype)
    by_max = LunarSeg(root, "train")[0]["depth"][0].numpy()
    np.testing.assert_allclose(by_max, depth / depth.max(), rtol=1e-6)
    assert by_max.max() == pytest.approx(1.0)
    metric = LunarSeg(root, "train", depth_mode="metric", max_range_m=4.0)[0]["depth"][0].numpy()
    if dtype == np.uint16:  # millimetres: metres / 4 m, clipped at 1
        np.testing.assert_allclose(metric, np.clip(depth / 1000 / 4.0, 0, 1), rtol=1e-6)
        assert metric.max() == 1.0 and metric.min() == pytest.approx(0.25)
    else:  # unknown scale: full-scale convention, code / 255
        np.testing.assert_allclose(metric, depth / 255, rtol=1e-6)


def test_all_zero_depth_stays_zero(tmp_path):
    root = make_dataset(tmp_path)
    write_png(file_of(root, "lunarseg", "depth", "a"), np.zeros((H, W), np.uint16))
    for mode in ("max", "metric"):
        d = LunarSeg(root, "train", depth_mode=mode)[0]["depth"]
        assert torch.isfinite(d).all() and float(d.abs().max()) == 0.0


def test_depth_metres_helper(tmp_path):
    root = make_dataset(tmp_path / "l")
    _, depth, _ = sample_arrays(0)
    np.testing.assert_allclose(LunarSeg(root, "train").depth_metres(0), depth / 1000, rtol=1e-6)
    npo = make_dataset(tmp_path / "n", "npo")
    assert NPO(npo, "train").depth_metres(0) is None  # NPO units are undocumented
    assert NPO(npo, "train", depth_scale_m=0.01).depth_metres(0)[0, 0] == pytest.approx(depth[0, 0] / 100)
    eight = make_dataset(tmp_path / "e", depth_dtype=np.uint8)
    assert LunarSeg(eight, "train").depth_metres(0) is None


def refused(root, file: str, text: str, match: str) -> None:
    """Writing `text` to `root/file` makes the train split unreadable with an error matching `match`."""
    (root / file).write_text(text)
    with pytest.raises(DatasetError, match=match):
        LunarSeg(root, "train")


def test_scenes_from_csv(tmp_path):
    root = make_dataset(tmp_path)
    (root / "scenes.csv").write_text("name,scene\na,HF\nb,LR\nc,HR\nd,LF\ne,HF\nf,\n")
    assert LunarSeg(root, "train").scenes == ["HF", "LR", "HR"]
    test = LunarSeg(root, "test")
    assert test.scenes == ["HF", ""] and test[0]["scene"] == "HF"
    assert LunarSeg(root, "train", limit=2).scenes == ["HF", "LR"]
    refused(
        root, "scenes.csv", "a,HF\nb,LR\n", r"scenes\.csv: no row for sample 'c'"
    )  # header optional; c has no row
    refused(root, "scenes.csv", "name,scene\na,XX\n", r"scenes\.csv: line 2: unknown scene 'XX'")


def test_splits_of_reads_every_present_split(tmp_path):
    root = make_dataset(tmp_path, splits={"train": ["a", "b"], "test": ["c"]})  # no validation.txt
    present = splits_of(root)
    assert list(present) == ["train", "test"] and present["test"].names == ["c"]
    assert all(isinstance(ds, LunarSeg) and ds.size is None and ds.augment is None for ds in present.values())
    with pytest.raises(DatasetError, match=r"no split file"):
        splits_of(tmp_path / "empty")


def test_scenes_from_per_scene_split_files(tmp_path):
    root = make_dataset(tmp_path)
    (root / "train_HF.txt").write_text("a\nc\n")
    (root / "train_LR.txt").write_text("b\n")
    assert LunarSeg(root, "train").scenes == ["HF", "LR", "HF"]
    assert LunarSeg(root, "test").scenes == ["", ""]  # no per-scene files for test
    hf = LunarSeg(root, "train_HF")  # a per-scene list used as a split
    assert hf.names == ["a", "c"] and hf.scenes == ["HF", "HF"]
    refused(root, "train_HR.txt", "b\n", r"train_LR\.txt: name 'b' is also in train_HR\.txt")
    refused(root, "train_HR.txt", "zz\n", r"train_HR\.txt: name 'zz' is not in train\.txt")


def test_limit_and_blank_lines(tmp_path):
    root = make_dataset(tmp_path)
    (root / "train.txt").write_text("  a \n\n b\nc\n\n")
    assert LunarSeg(root, "train").names == ["a", "b", "c"]
    assert LunarSeg(root, "train", limit=2).names == ["a", "b"] and len(LunarSeg(root, "train", limit=0)) == 0


def test_build_dataset_from_config(tmp_path):
    root = make_dataset(tmp_path, "npo")
    cfg = {
        "dataset": "npo",
        "root": str(root),
        "size": [6, 8],
        "depth_mode": "metric",
        "max_range_m": 10.0,
        "augment": {"hflip": 1.0},
        "limit": 2,
        "num_workers": 0,
    }
    train = build_dataset(cfg, "train", train=True, seed=3)
    evaluation = build_dataset(cfg, "train", train=False)
    assert isinstance(train, NPO) and len(train) == 2 and train.seed == 3
    assert train.augment is not None and evaluation.augment is None  # never augment evaluation data
    assert train[0]["rgb"].shape == (3, 6, 8) and train.depth_mode == "metric" and train.max_range_m == 10.0
    assert torch.equal(train[0]["label"], evaluation[0]["label"].flip(-1))
    lunar = make_dataset(tmp_path / "lunar")
    assert type(build_dataset({"root": str(lunar)}, "test", train=False)) is LunarSeg  # the default
    with pytest.raises(LusegError, match=r"data\.dataset"):
        build_dataset({**cfg, "dataset": "kitti"}, "train", train=True)
    with pytest.raises(LusegError, match="unknown key"):
        build_dataset({**cfg, "augmnet": None}, "train", train=True)
    with pytest.raises(LusegError, match="depth_mode"):
        build_dataset({**cfg, "depth_mode": "log"}, "train", train=True)
    with pytest.raises(LusegError, match=r"data\.size"):
        build_dataset({**cfg, "size": [0, 8]}, "train", train=True)


def test_missing_split_file_names_the_file(tmp_path):
    root = make_dataset(tmp_path)
    with pytest.raises(DatasetError, match=r"trainval\.txt: missing split file"):
        LunarSeg(root, "trainval")
