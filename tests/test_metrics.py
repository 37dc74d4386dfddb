"""Tests for luseg.metrics against independent pixel loops and the paper's Table I arithmetic."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch

from luseg.bootstrap import bootstrap_miou
from luseg.errors import LusegError
from luseg.metrics import (
    ConfusionMatrix,
    SplitCounts,
    absent_classes,
    batch_confusion,
    compute_metrics,
)

NAN = float("nan")
NAMES = ("background", "negative", "positive")


# --- independent references -------------------------------------------------------------------------------
def loop_matrix(pred, target, num_classes=3, ignore=255):
    """Confusion matrix by an explicit loop over pixels, rows = GT."""
    m = [[0] * num_classes for _ in range(num_classes)]
    for p, t in zip(np.asarray(pred).ravel().tolist(), np.asarray(target).ravel().tolist()):
        if t == ignore:
            continue
        m[t][p] += 1
    return np.array(m, dtype=np.int64)


def loop_metrics(m):
    """Per-class metrics from TP/FP/FN written out element by element (harmonic-mean F1)."""
    c = len(m)
    out = {}
    for k in range(c):
        tp = int(m[k][k])
        fn = sum(int(m[k][j]) for j in range(c) if j != k)
        fp = sum(int(m[i][k]) for i in range(c) if i != k)
        rec = tp / (tp + fn) if tp + fn else NAN
        prec = tp / (tp + fp) if tp + fp else NAN
        iou = tp / (tp + fp + fn) if tp + fp + fn else NAN
        if tp + fp + fn == 0:
            f1 = NAN
        elif tp == 0:
            f1 = 0.0
        else:
            f1 = 2 * prec * rec / (prec + rec)
        out[k] = {"acc": rec, "precision": prec, "iou": iou, "f1": f1}
    return out


def nanmean(values):
    kept = [v for v in values if not math.isnan(v)]
    return sum(kept) / len(kept) if kept else NAN


def assert_close(a, b, tol=1e-12):
    if math.isnan(b):
        assert math.isnan(a), (a, b)
    else:
        assert a == pytest.approx(b, abs=tol), (a, b)


def random_labels(rng, shape, ignore_frac=0.2, num_classes=3):
    target = rng.integers(0, num_classes, size=shape)
    target[rng.random(shape) < ignore_frac] = 255
    pred = rng.integers(0, num_classes, size=shape)
    return pred, target


# --- ConfusionMatrix ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", range(4))
def test_matrix_matches_pixel_loop_numpy_and_torch(seed):
    rng = np.random.default_rng(seed)
    pred, target = random_labels(rng, (2, 13, 17))
    # Predictions at ignored pixels are irrelevant, even invalid ones.
    pred_with_junk = pred.copy()
    pred_with_junk[target == 255] = 200
    expected = loop_matrix(pred, target)
    assert expected.sum() == (target != 255).sum()

    cm_np = ConfusionMatrix().update(pred_with_junk, target)
    np.testing.assert_array_equal(cm_np.matrix, expected)
    assert cm_np.matrix.dtype == np.int64

    cm_t = ConfusionMatrix().update(
        torch.from_numpy(pred_with_junk).to(torch.uint8), torch.from_numpy(target)
    )
    np.testing.assert_array_equal(cm_t.matrix, expected)
    # Any shape: flat prediction against a [2, 13, 17] target, non-contiguous tensors.
    cm_flat = ConfusionMatrix().update(pred.ravel(), target.astype(np.uint16))
    np.testing.assert_array_equal(cm_flat.matrix, expected)
    pt = torch.from_numpy(pred).transpose(1, 2)
    tt = torch.from_numpy(target).transpose(1, 2)
    np.testing.assert_array_equal(ConfusionMatrix().update(pt, tt).matrix, expected)


@pytest.mark.parametrize("seed", range(6))
def test_metrics_match_independent_formulas(seed):
    rng = np.random.default_rng(100 + seed)
    m = rng.integers(0, 50, size=(3, 3))
    if seed >= 3:  # zero out some rows/columns to hit NaN and zero paths
        m[seed - 3, :] = 0
        if seed == 5:
            m[:, 1] = 0
    got = compute_metrics(m)
    ref = loop_metrics(m.tolist())
    assert list(got) == [f"{k}_{n}" for n in NAMES for k in ("acc", "precision", "iou", "f1")] + [
        "mAcc",
        "mIoU",
        "mF1",
        "mAcc_all",
        "mIoU_all",
        "mF1_all",
        "aAcc",
    ]
    for k, name in enumerate(NAMES):
        for key in ("acc", "precision", "iou", "f1"):
            assert_close(got[f"{key}_{name}"], ref[k][key])
    for key, label in (("acc", "mAcc"), ("iou", "mIoU"), ("f1", "mF1")):
        assert_close(got[label], nanmean([ref[1][key], ref[2][key]]))
        assert_close(got[label + "_all"], nanmean([ref[k][key] for k in range(3)]))
        zero = [0.0 if math.isnan(ref[k][key]) else ref[k][key] for k in (1, 2)]
        assert_close(compute_metrics(m, average="nan_to_zero")[label], sum(zero) / 2)
    total = m.sum()
    assert_close(got["aAcc"], np.trace(m) / total if total else NAN)
    for v in got.values():
        assert math.isnan(v) or 0.0 <= v <= 1.0


def test_table_one_arithmetic():
    # Negative IoU 8835/10000 and positive IoU 9723/10000 exactly (LuSeg Table I, LunarSeg).
    m = np.array(
        [
            [100_000, 565, 127],  # GT background
            [600, 8_835, 0],  # GT negative: FN 600, FP 565 -> FP + FN = 1165
            [150, 0, 9_723],  # GT positive: FN 150, FP 127 -> FP + FN = 277
        ]
    )
    r = ConfusionMatrix.from_matrix(m).compute()
    assert r["iou_negative"] == pytest.approx(0.8835, abs=1e-12)
    assert r["iou_positive"] == pytest.approx(0.9723, abs=1e-12)
    assert r["mIoU"] == pytest.approx(0.9279, abs=1e-4)
    for name in NAMES:
        iou = r[f"iou_{name}"]
        assert r[f"f1_{name}"] == pytest.approx(2 * iou / (1 + iou), abs=1e-12)
    assert r["f1_negative"] == pytest.approx(0.9381, abs=1e-4)
    assert r["f1_positive"] == pytest.approx(0.9860, abs=1e-4)
    assert r["mF1"] == pytest.approx(0.9621, abs=1e-4)
    assert r["mIoU_all"] == pytest.approx((r["iou_background"] + 0.8835 + 0.9723) / 3, abs=1e-12)


def test_class_absent_from_gt_and_prediction_is_nan_and_excluded():
    m = np.array([[50, 5, 0], [4, 20, 0], [0, 0, 0]])
    r = compute_metrics(m)
    for key in ("acc", "precision", "iou", "f1"):
        assert math.isnan(r[f"{key}_positive"])
    assert r["mIoU"] == pytest.approx(20 / 29)
    assert r["mIoU_all"] == pytest.approx((50 / 59 + 20 / 29) / 2)
    assert r["mAcc"] == pytest.approx(20 / 24)
    assert absent_classes(m) == [2]
    # The lab-sun convention counts the NaN as 0.
    z = compute_metrics(m, average="nan_to_zero")
    assert z["mIoU"] == pytest.approx(20 / 29 / 2)
    assert math.isnan(z["iou_positive"])  # per-class values are the same under both rules


def test_present_but_never_predicted_and_predicted_but_absent():
    m = np.array([[50, 5, 0], [4, 20, 0], [7, 0, 0]])  # positive: 7 GT pixels, never predicted
    r = compute_metrics(m)
    assert math.isnan(r["precision_positive"])
    assert r["acc_positive"] == 0.0
    assert r["iou_positive"] == 0.0
    assert r["f1_positive"] == 0.0
    assert r["mIoU"] == pytest.approx(20 / 29 / 2)  # counted, not excluded
    # Predicted but absent from GT: recall NaN (left out of mAcc), precision/IoU/F1 0.
    m2 = np.array([[50, 5, 3], [4, 20, 0], [0, 0, 0]])
    r2 = compute_metrics(m2)
    assert math.isnan(r2["acc_positive"])
    assert r2["precision_positive"] == 0.0 and r2["iou_positive"] == 0.0 and r2["f1_positive"] == 0.0
    assert r2["mAcc"] == pytest.approx(20 / 24)
    assert absent_classes(m2) == []


def test_empty_matrix_gives_nan_everywhere():
    r = ConfusionMatrix().compute()
    assert all(math.isnan(v) for v in r.values())
    assert math.isnan(compute_metrics(np.zeros((3, 3), int), average="nan_to_zero")["aAcc"])


def test_invalid_inputs_raise():
    cm = ConfusionMatrix()
    good = np.zeros((2, 2), dtype=np.int64)
    with pytest.raises(ValueError, match="target holds class id 3"):
        cm.update(good, np.array([[0, 3], [1, 2]]))
    with pytest.raises(ValueError, match="target holds class id -1"):
        cm.update(good, torch.tensor([[0, -1], [1, 2]]))
    with pytest.raises(ValueError, match="pred holds class id 4"):
        cm.update(np.array([[0, 4], [1, 2]]), good)
    with pytest.raises(ValueError, match="argmax"):
        cm.update(torch.zeros(2, 2), good)
    with pytest.raises(ValueError, match="integer"):
        cm.update(np.zeros((2, 2)), good)
    with pytest.raises(ValueError, match="elements"):
        cm.update(good, np.zeros(5, dtype=np.int64))
    assert cm.matrix.sum() == 0  # nothing half-added
    with pytest.raises(ValueError):
        compute_metrics(np.zeros((3, 2)))
    with pytest.raises(ValueError):
        compute_metrics(np.eye(3), average="mean")
    with pytest.raises(ValueError):
        ConfusionMatrix.from_matrix(-np.eye(3))


def test_ignore_index_none_and_other_class_counts():
    pred = np.array([0, 1, 3, 2])
    target = np.array([0, 1, 3, 3])
    cm = ConfusionMatrix(num_classes=4, ignore_index=None).update(pred, target)
    np.testing.assert_array_equal(cm.matrix, loop_matrix(pred, target, 4, ignore=None))
    r = cm.compute()
    assert "iou_class3" in r and r["iou_class3"] == pytest.approx(0.5)
    assert r["mIoU"] == pytest.approx((1.0 + 0.0 + 0.5) / 3)  # obstacles = every class but 0


def test_merge_equals_update_on_concatenation_and_reset():
    rng = np.random.default_rng(7)
    p1, t1 = random_labels(rng, (3, 8, 9))
    p2, t2 = random_labels(rng, (5, 8, 9))
    a = ConfusionMatrix().update(p1, t1)
    b = ConfusionMatrix().update(p2, t2)
    assert a.merge(b) is a
    both = ConfusionMatrix().update(np.concatenate([p1, p2]), np.concatenate([t1, t2]))
    np.testing.assert_array_equal(a.matrix, both.matrix)
    assert a.compute() == both.compute()
    copy = ConfusionMatrix.from_matrix(a.matrix)
    np.testing.assert_array_equal(copy.matrix, both.matrix)
    copy.matrix[0, 0] = 10**9  # .matrix is a copy
    np.testing.assert_array_equal(copy.matrix, both.matrix)
    a.reset()
    assert a.matrix.sum() == 0
    with pytest.raises(ValueError):
        a.merge(ConfusionMatrix(num_classes=4))


# --- per-image / per-scene counts ----------------------------------------------------------------------------
def test_batch_confusion_matches_per_image_loops():
    rng = np.random.default_rng(11)
    pred, target = random_labels(rng, (4, 7, 6))
    per = batch_confusion(torch.from_numpy(pred), torch.from_numpy(target))
    assert per.shape == (4, 3, 3) and per.dtype == np.int64
    for i in range(4):
        np.testing.assert_array_equal(per[i], loop_matrix(pred[i], target[i]))


def _filled_counts(keep_images):
    rng = np.random.default_rng(3)
    counts = SplitCounts(keep_images=keep_images)
    scenes = ["HF", "HR", "LF", "HF", "LR", "", "HR"]
    names = [f"img{i:03d}" for i in range(len(scenes))]
    preds, targets = random_labels(rng, (len(scenes), 10, 12))
    for start in (0, 3, 5):  # uneven batches
        stop = {0: 3, 3: 5, 5: 7}[start]
        counts.update(
            torch.from_numpy(preds[start:stop]),
            torch.from_numpy(targets[start:stop]),
            scenes[start:stop],
            names[start:stop],
        )
    return counts, preds, targets, scenes, names


def test_split_counts_scenes_sum_to_total_and_match_loops():
    counts, preds, targets, scenes, names = _filled_counts(keep_images=True)
    np.testing.assert_array_equal(counts.total.matrix, loop_matrix(preds, targets))
    assert sorted(counts.scenes) == ["", "HF", "HR", "LF", "LR"]
    np.testing.assert_array_equal(sum(cm.matrix for cm in counts.scenes.values()), counts.total.matrix)
    hf = [i for i, s in enumerate(scenes) if s == "HF"]
    np.testing.assert_array_equal(counts.scenes["HF"].matrix, loop_matrix(preds[hf], targets[hf]))
    assert counts.image_names == names and counts.image_scenes == scenes
    assert counts.images.shape == (7, 3, 3)
    for i in range(7):
        np.testing.assert_array_equal(counts.images[i], loop_matrix(preds[i], targets[i]))
    summary = counts.summary()
    assert summary["total"] == counts.total.compute()
    assert summary["scenes"]["LF"] == counts.scenes["LF"].compute()


def test_split_counts_npz_round_trip(tmp_path):
    for keep in (False, True):
        counts, *_ = _filled_counts(keep_images=keep)
        path = tmp_path / f"eval_{keep}" / "test_counts.npz"
        counts.save_npz(path)
        assert sorted(os.listdir(path.parent)) == [path.name]  # no temporary file left behind
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
        expected = {"version", "num_classes", "ignore_index", "total", "scene/", "scene/HF", "scene/HR"}
        expected |= {"scene/LF", "scene/LR"} | ({"images", "image_names", "image_scenes"} if keep else set())
        assert keys == expected
        back = SplitCounts.load_npz(path)
        assert back.keep_images == keep and back.ignore_index == 255 and back.num_classes == 3
        np.testing.assert_array_equal(back.total.matrix, counts.total.matrix)
        assert set(back.scenes) == set(counts.scenes)
        for key, cm in counts.scenes.items():
            np.testing.assert_array_equal(back.scenes[key].matrix, cm.matrix)
        np.testing.assert_array_equal(back.images, counts.images)
        assert back.image_names == counts.image_names and back.image_scenes == counts.image_scenes


def test_split_counts_merge_and_bad_files(tmp_path):
    a, *_ = _filled_counts(keep_images=True)
    b, *_ = _filled_counts(keep_images=True)
    total = a.total.matrix * 2
    a.merge(b)
    np.testing.assert_array_equal(a.total.matrix, total)
    assert a.images.shape == (14, 3, 3) and len(a.image_names) == 14
    np.testing.assert_array_equal(a.images.sum(axis=0), total)

    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip file")
    with pytest.raises(LusegError, match=r"junk\.npz"):
        SplitCounts.load_npz(junk)
    with pytest.raises(LusegError, match="cannot read"):
        SplitCounts.load_npz(tmp_path / "missing.npz")
    arrays = a.to_arrays()
    arrays["scene/HF"] = arrays["scene/HF"] + 1  # breaks the scene-sum invariant
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(LusegError, match="do not sum"):
        SplitCounts.load_npz(bad)
    with pytest.raises(ValueError, match="name per image"):
        SplitCounts(keep_images=True).update(np.zeros((2, 3, 3), int), np.zeros((2, 3, 3), int), ["a", "b"])


# --- bootstrap ---------------------------------------------------------------------------------------------
def _synthetic_images(n, seed):
    """Per-image matrices with per-image variation in how well each obstacle class is segmented."""
    rng = np.random.default_rng(seed)
    mats = np.zeros((n, 3, 3), dtype=np.int64)
    for i in range(n):
        for c in (1, 2):
            gt = rng.integers(50, 200)
            hit = rng.binomial(gt, rng.uniform(0.5, 0.95))
            mats[i, c, c] = hit
            mats[i, c, 0] = gt - hit
            mats[i, 0, c] = rng.integers(0, 40)
        mats[i, 0, 0] = 5000
    return mats


def test_bootstrap_matches_naive_loop_and_is_deterministic():
    mats = _synthetic_images(40, seed=0)
    r = bootstrap_miou(mats, n_boot=300, seed=5)
    # Naive: the same index draws, summed one resample at a time.
    idx = np.random.default_rng(5).integers(0, 40, size=(300, 40))
    naive = [compute_metrics(mats[row].sum(axis=0))["mIoU"] for row in idx]
    assert r["mean"] == pytest.approx(np.mean(naive), abs=1e-12)
    assert r["low"] == pytest.approx(np.quantile(naive, 0.025), abs=1e-12)
    assert r["high"] == pytest.approx(np.quantile(naive, 0.975), abs=1e-12)
    assert r["point"] == pytest.approx(compute_metrics(mats.sum(axis=0))["mIoU"], abs=1e-15)
    assert r["low"] <= r["point"] <= r["high"]
    assert bootstrap_miou(mats, n_boot=300, seed=5) == r
    assert bootstrap_miou(mats, n_boot=300, seed=6) != r
    assert r["n_boot"] == 300 and r["n_images"] == 40


def test_bootstrap_narrower_with_more_images():
    small = bootstrap_miou(_synthetic_images(20, seed=1), n_boot=400, seed=0)
    large = bootstrap_miou(_synthetic_images(500, seed=1), n_boot=400, seed=0)
    for r in (small, large):
        assert r["low"] <= r["point"] <= r["high"]
    assert (large["high"] - large["low"]) < 0.5 * (small["high"] - small["low"])


def test_bootstrap_chunking_and_errors():
    mats = _synthetic_images(3000, seed=2)  # chunk = 4e6 // 3000 = 1333 resamples, so 2 chunks
    r = bootstrap_miou(mats, n_boot=2000, seed=0)
    assert r["low"] < r["point"] < r["high"]
    with pytest.raises(ValueError):
        bootstrap_miou(np.zeros((0, 3, 3), int))
    with pytest.raises(ValueError):
        bootstrap_miou(mats, ci=1.5)
