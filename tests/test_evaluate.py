"""Evaluation, single-frame prediction and their CLI (luseg.evaluation)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch
from dataset_files import file_of, make_dataset
from test_train import (
    restore_threads,  # noqa: F401 - autouse fixture: threads restored per test
    tiny_config,
    write_experiments,
)

from luseg import CLASS_COLORS
from luseg.cli import main
from luseg.data import build_dataset
from luseg.data.toy import write_toy_dataset
from luseg.errors import LusegError
from luseg.evaluation.evaluate import evaluate_run, load_run_model, prepare_for_inference
from luseg.evaluation.predict import frame_item
from luseg.metrics import SplitCounts
from luseg.runs import Run, read_json
from luseg.training.trainer import train


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """(run, dataset root) of a 2-epoch tiny run; the test split has 5 images (an odd last batch)."""
    base = tmp_path_factory.mktemp("evaluate")
    data = write_toy_dataset(base / "toy", size=(32, 32))
    experiments = write_experiments(base / "experiments", data)
    cfg = tiny_config(experiments, **{"train.epochs": 2, "eval.test_after_train": False})
    return Run(train(cfg, base / "run", experiments=experiments)), data


def _reference_counts(run: Run, checkpoint: str) -> tuple[np.ndarray, list[str], list[str]]:
    """Per-image confusion matrices by hand: one image at a time, numpy bincount of gt*3+pred."""
    model, cfg, _ = load_run_model(run, checkpoint)
    infer = prepare_for_inference(model, "fp32")
    test = build_dataset(cfg["data"], "test", train=False)
    out = []
    for i in range(len(test)):
        item = test[i]
        pred = infer({k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()}).argmax(
            1
        )[0]
        keep = item["label"] != 255
        codes = (item["label"][keep] * 3 + pred[keep]).numpy()
        out.append(np.bincount(codes, minlength=9).reshape(3, 3))
    return np.stack(out), list(test.names), list(test.scenes)


@pytest.mark.parametrize("checkpoint", ["best", "last"])
def test_evaluate_counts_every_test_image_once(trained, checkpoint):
    run, _ = trained
    record = evaluate_run(run.path, "test", checkpoint, batch_size=2)  # 5 images: batches 2, 2, 1
    counts = SplitCounts.load_npz(run.eval_counts("test"))
    images, names, scenes = _reference_counts(run, checkpoint)
    assert counts.images.shape == (5, 3, 3) and counts.image_names == names and counts.image_scenes == scenes
    assert np.array_equal(counts.images, images)
    assert np.array_equal(counts.total.matrix, images.sum(0))
    scene_sum = sum(cm.matrix for cm in counts.scenes.values())
    assert np.array_equal(scene_sum, counts.total.matrix) and set(counts.scenes) == set(scenes)

    on_disk = json.loads(run.eval_json("test").read_text())
    assert on_disk == json.loads(json.dumps(record, allow_nan=True).replace("NaN", "null"))
    assert on_disk["n_images"] == 5 and on_disk["checkpoint"] == checkpoint
    assert on_disk["selected_on"] == ("validation" if checkpoint == "best" else "last epoch")
    assert (
        on_disk["pixels"] == int(images.sum()) and on_disk["pixels"] == 5 * 32 * 32 - 5 * 3
    )  # ignore pixels
    assert on_disk["metrics"]["mIoU"] == pytest.approx(counts.total.compute()["mIoU"], nan_ok=True)
    assert sum(s["n_images"] for s in on_disk["scenes"].values()) == 5


def test_cli_evaluate_validation_split(trained, capsys):
    run, _ = trained
    assert main(["evaluate", str(run.path), "--split", "validation", "--checkpoint", "last"]) == 0
    out = capsys.readouterr().out
    assert "validation: 4 images, checkpoint last" in out and "mIoU" in out
    assert json.loads(run.eval_json("validation").read_text())["n_images"] == 4
    assert main(["evaluate", str(run.path.parent / "missing")]) == 2
    assert "not a run folder" in capsys.readouterr().err


def test_predict_overlay_at_the_input_size(trained, tmp_path, capsys):
    run, data = trained
    # A frame of another size than the run's 32x32 input: the output comes back at 40x56.
    rgb = cv2.resize(cv2.imread(str(data / "image" / "00013.png")), (56, 40), interpolation=cv2.INTER_NEAREST)
    depth = cv2.resize(cv2.imread(str(data / "depth" / "00013.png"), cv2.IMREAD_UNCHANGED), (56, 40))
    cv2.imwrite(str(tmp_path / "a.png"), rgb)
    cv2.imwrite(str(tmp_path / "b.png"), depth)
    out, labels = tmp_path / "pred.png", tmp_path / "labels.png"
    args = [
        "predict",
        "--run",
        str(run.path),
        "--rgb",
        str(tmp_path / "a.png"),
        "--depth",
        str(tmp_path / "b.png"),
    ]
    assert main([*args, "--out", str(out), "--labels", str(labels)]) == 0
    assert f"wrote {out} (56x40" in capsys.readouterr().out
    overlay = cv2.imread(str(out))[:, :, ::-1].astype(int)
    pred = cv2.imread(str(labels), cv2.IMREAD_UNCHANGED)
    assert overlay.shape == (40, 56, 3) and pred.shape == (40, 56) and set(np.unique(pred)) <= {0, 1, 2}
    source = rgb[:, :, ::-1].astype(int)
    background = pred == 0
    assert np.array_equal(overlay[background], source[background])  # background keeps the RGB
    for cls in (1, 2):
        hit = pred == cls
        expected = np.rint(0.5 * source[hit] + 0.5 * np.array(CLASS_COLORS[cls]))
        assert np.abs(overlay[hit] - expected).max(initial=0) <= 1

    # Bad input: one readable line naming the file, exit code 2.
    cv2.imwrite(str(tmp_path / "rgb_depth.png"), rgb)  # 3 channels where depth must be 1
    assert main([*args[:-1], str(tmp_path / "rgb_depth.png"), "--out", str(out)]) == 2
    assert "rgb_depth.png: depth has 3 channels" in capsys.readouterr().err
    cv2.imwrite(str(tmp_path / "small.png"), depth[:20])
    assert main([*args[:-1], str(tmp_path / "small.png"), "--out", str(out)]) == 2
    assert "small.png: size 56x20 does not match" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "pred.jpg")]) == 2
    assert "output must be a .png" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("layout", "depth_dtype", "settings"),
    [
        ("lunarseg", np.uint16, {"size": [8, 10], "depth_mode": "metric", "max_range_m": 10.0}),  # shrink
        ("lunarseg", np.uint16, {"size": [24, 20], "depth_mode": "inverse", "near_m": 2.0}),  # enlarge
        ("lunarseg", np.uint8, {"size": None, "depth_mode": "metric"}),  # 8-bit: the full-scale rule
        ("npo", np.uint16, {"size": [12, 16], "depth_mode": "max"}),
        ("npo", np.uint16, {"depth_mode": "metric", "depth_scale_m": 0.01}),
    ],
)
def test_predict_prepares_a_frame_byte_for_byte_as_its_dataset(tmp_path, layout, depth_dtype, settings):
    root = make_dataset(tmp_path / layout, layout, depth_dtype=depth_dtype)
    data_cfg = {"dataset": layout, "root": str(root), **settings}
    dataset = build_dataset(data_cfg, "test", train=False)
    for index, name in enumerate(dataset.names):
        rgb_png = file_of(root, layout, "rgb", name)
        batch, _ = frame_item(rgb_png, file_of(root, layout, "depth", name), data_cfg)
        item = dataset[index]
        for key in ("rgb", "depth"):
            assert batch[key][0].dtype == item[key].dtype and batch[key][0].shape == item[key].shape
            assert batch[key][0].numpy().tobytes() == item[key].numpy().tobytes(), (key, name)
        assert batch["label"][0].shape == item["label"].shape  # a frame has no ground truth: zeros
        assert batch["name"] == [rgb_png.stem] and batch["dataset"] == [item["dataset"]] == [layout]


def test_unknown_precision_and_missing_checkpoint(trained, tmp_path):
    run, _ = trained
    model, _, _ = load_run_model(run, "best")
    with pytest.raises(LusegError, match="precision 'int8'"):
        prepare_for_inference(model, "int8")
    bf16 = prepare_for_inference(model, "bf16")
    item = build_dataset(run.read_config()["data"], "test", train=False)[0]
    logits = bf16({k: (v[None] if isinstance(v, torch.Tensor) else [v]) for k, v in item.items()})
    assert logits.dtype == torch.float32 and logits.shape == (1, 3, 32, 32)
    empty = Run(tmp_path / "empty")
    empty.write_config(run.read_config())
    with pytest.raises(LusegError, match="no best checkpoint"):
        load_run_model(empty, "best")


def test_fast_precision_writes_beside_the_fp32_counts(trained):
    run, _ = trained
    fp32 = evaluate_run(run.path, "test", precision="fp32")
    fast = evaluate_run(run.path, "test", precision="fast")
    assert run.eval_json("test_fast").is_file() and run.eval_counts("test_fast").is_file()
    assert fast["precision"] == "fast" and fp32["precision"] == "fp32"
    # The fp32 record the tables read is untouched by the fast evaluation.
    assert read_json(run.eval_json("test"))["precision"] == "fp32"
    assert fast["n_images"] == fp32["n_images"]
