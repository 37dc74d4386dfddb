"""`luseg view` and the viewer layer luseg.viz.

Headless: recordings are written to tmp, read back with `rerun.chunk.RrdReader` and checked with
`rerun rrd verify`; the viewer is never spawned. The end-to-end test trains two tiny registered
models for one epoch on a toy LunarSeg-layout dataset and runs the real CLI on their sweep folder.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import rerun as rr
import torch
import yaml
from conftest import TinyRGBD
from rerun.chunk import RrdReader

import luseg.cli
from luseg import CLASS_COLORS
from luseg.config import resolve
from luseg.data.depth import normalise
from luseg.data.toy import write_toy_dataset
from luseg.errors import LusegError
from luseg.metrics import ConfusionMatrix
from luseg.models.registry import register_model
from luseg.report.collect import Collection
from luseg.runs import Run
from luseg.training.trainer import train
from luseg.viz.error_map import ERROR_CLASSES, error_map, frame_miou
from luseg.viz.frames import Frame
from luseg.viz.rerun_log import curve_points, write_recording
from luseg.viz.selection import find_runs, label_configs, models_from_labels, models_from_runs, select_runs
from luseg.viz.sheet import (
    SHEET_GAP,
    colorize_depth,
    legend_groups,
    legend_layout,
    render_sheet,
    sheet_shape,
    sheet_titles,
    write_sheet,
)

RERUN_CLI = Path(sys.executable).parent / "rerun"
FIXTURE_RUNS = Path(__file__).parent / "fixtures" / "runs"


@pytest.fixture(autouse=True)
def strict_rerun(monkeypatch):
    """RERUN_STRICT=1 for subprocesses; the SDK reads it at import, so switch the live flag too."""
    monkeypatch.setenv("RERUN_STRICT", "1")
    previous = rr.strict_mode()
    rr.set_strict_mode(True)
    yield
    rr.set_strict_mode(previous)


# --- synthetic data ---------------------------------------------------------------------------------


def synthetic(n: int = 3, h: int = 24, w: int = 32, labels=("luseg", "luseg-λ0")):
    """Frames with two discs, a perfect and a shifted prediction, and 4 epochs of curves per model."""
    yy, xx = np.mgrid[0:h, 0:w]
    frames = []
    for i in range(n):
        gt = np.zeros((h, w), np.uint8)
        if i != n - 1:  # the last frame has no obstacle at all: its mIoU is NaN
            gt[(yy - 8) ** 2 + (xx - 8) ** 2 < 16] = 1
            gt[(yy - 14) ** 2 + (xx - 22) ** 2 < 25] = 2
        gt[0, :2] = 255
        rgb = np.stack([xx * 7, yy * 9, np.full_like(xx, 60 + 20 * i)], -1).astype(np.uint8)
        metres = (20.0 - 15.0 * yy / h).astype(np.float32)
        depth = inverse_depth(metres)
        frames.append(Frame(rgb, depth, gt, metres, f"{i:05d}", "HF", "inverse: 1 m / z"))
    models = models_from_labels(list(labels))
    preds = {
        models[0].key: [np.where(f.gt == 255, 0, f.gt).astype(np.uint8) for f in frames],
        models[1].key: [np.roll(np.where(f.gt == 255, 0, f.gt), 3, axis=1).astype(np.uint8) for f in frames],
    }
    curves = {
        m.key: [
            {
                "epoch": e,
                "lr": 0.01 * 0.5**e,
                "loss": {"total": 1.0 / e, "lovasz": 0.5 / e},
                "val": {"mIoU": 0.1 * e},
            }
            for e in range(1, 5)
        ]
        for m in models
    }
    return frames, models, preds, curves


def inverse_depth(metres: np.ndarray) -> np.ndarray:
    """The `inverse` network input (near_m 1 m) of depth in metres, as the datasets compute it."""
    codes = np.rint(metres * 1000).astype(np.uint16)
    return normalise(codes, "inverse", scale_m=0.001, max_range_m=65.535)


def ground_with_rock(h: int = 48, w: int = 64):
    """Depth in metres of a flat ground seen by a level camera (z = 60 m at the horizon row 8, 2 m at
    the bottom: 1/z linear in the row), sky 0 above, and a rock 0.5 m proud of the ground at ~5 m."""
    rows = np.arange(h, dtype=np.float32)[:, None]
    inv = 1 / 60 + (0.5 - 1 / 60) * (rows - 8) / (h - 1 - 8)
    metres = np.where(rows >= 8, 1 / np.maximum(inv, 1e-6), 0).repeat(w, 1).astype(np.float32)
    r = int(np.argmin(np.abs(metres[:, 0] - 5.0)))
    rock = (slice(r - 2, r + 3), slice(28, 36))
    metres[rock] -= 0.5
    return metres, rock


def chunks_of(path: Path):
    return RrdReader(path).store().stream().to_chunks()


def timeline_values(chunks, entity: str, timeline: str) -> list[int]:
    values = []
    for c in chunks:
        if c.entity_path == entity and not c.is_static and timeline in c.timeline_names:
            values += c.to_record_batch().column(timeline).to_pylist()
    return sorted(values)


def verify(path: Path) -> None:
    done = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


# --- pixels -----------------------------------------------------------------------------------------


def test_error_map_classes():
    gt = np.array([[0, 0, 1, 1, 2, 2, 255]], np.uint8)
    pred = np.array([[0, 2, 1, 0, 1, 2, 1]], np.uint8)
    assert error_map(pred, gt).tolist() == [[0, 2, 0, 1, 3, 0, 4]]
    ids = [i for i, _, _ in ERROR_CLASSES]
    names = [n for _, n, _ in ERROR_CLASSES]
    assert ids == [0, 1, 2, 3, 4] and names[1:3] == ["missed obstacle (FN)", "false alarm (FP)"]
    assert len({c for _, _, c in ERROR_CLASSES}) == len(ERROR_CLASSES)  # distinct colours
    with pytest.raises(ValueError):
        error_map(pred[:, :3], gt)


def test_frame_miou_matches_the_confusion_matrix():
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 3, (20, 30)).astype(np.uint8)
    gt[:2] = 255
    pred = rng.integers(0, 3, (20, 30)).astype(np.uint8)
    expected = ConfusionMatrix().update(torch.from_numpy(pred), torch.from_numpy(gt)).compute()["mIoU"]
    assert frame_miou(pred, gt) == pytest.approx(expected)
    assert frame_miou(gt.clip(0, 2), gt) == 1.0
    assert np.isnan(frame_miou(np.zeros_like(gt), np.zeros_like(gt)))


def test_curve_points_take_loss_terms_lr_and_val_miou():
    rows = [
        {"epoch": 1, "lr": 0.1, "loss": {"total": 2.0, "ce": 1.5}, "val": {"mIoU": 0.2}},
        {"epoch": 2, "lr": 0.05, "loss": {"total": 1.0, "ce": 0.8}, "val": {"mIoU": None}},
    ]
    series = curve_points(rows)
    assert series["total"] == [(1, 2.0), (2, 1.0)]
    assert series["lr"] == [(1, 0.1), (2, 0.05)]
    assert series["val_mIoU"] == [(1, 0.2)]  # null (NaN on disk) leaves a gap
    assert set(series) == {"total", "ce", "lr", "val_mIoU"}


# --- the recording ----------------------------------------------------------------------------------


def test_recording_layout_reads_back_and_verifies(tmp_path):
    frames, models, preds, curves = synthetic(n=3)
    path = write_recording(tmp_path / "viz.rrd", models, frames, preds, curves, rec_id="test-rec")
    assert path.is_file() and not list(tmp_path.glob(".*tmp"))
    reader = RrdReader(path)
    (recording,) = reader.recordings()
    assert (recording.application_id, recording.recording_id) == ("luseg-view", "test-rec")
    assert reader.blueprints(), "the default blueprint must be embedded in the file"
    chunks = chunks_of(path)
    keys = [m.key for m in models]
    assert keys == ["luseg", "luseg-λ0"]
    expected = {"/", "/rgb", "/depth", "/depth/metres", "/gt", "/error", "/info"}
    for k in keys:
        expected |= {f"/pred/{k}", f"/error/{k}", f"/metrics/miou/{k}"}
        expected |= {f"/train/{k}/{t}" for t in ("total", "lovasz", "lr", "val_mIoU")}
    assert expected == {c.entity_path for c in chunks if not c.entity_path.startswith("/__")}  # __properties
    inputs = ("/rgb", "/depth", "/depth/metres", "/gt")
    for entity in (*inputs, *(f"/pred/{k}" for k in keys), *(f"/error/{k}" for k in keys)):
        assert timeline_values(chunks, entity, "frame") == [0, 1, 2], entity
    # Frame 2 has no obstacles: no mIoU point there; frame 0 of the perfect model scores 1.
    miou = [c for c in chunks if c.entity_path == "/metrics/miou/luseg" and not c.is_static]
    assert timeline_values(chunks, "/metrics/miou/luseg", "frame") == [0, 1]
    values = [v for c in miou for v in c.to_record_batch().column("Scalars:scalars").to_pylist()]
    assert np.allclose(np.concatenate(values), 1.0)
    # Curves live on `step` only, one point per epoch, with a static SeriesLines name.
    total = [c for c in chunks if c.entity_path == "/train/luseg/total"]
    assert timeline_values(chunks, "/train/luseg/total", "step") == [1, 2, 3, 4]
    assert all("frame" not in c.timeline_names for c in total)
    static = [c for c in total if c.is_static]
    assert static and "SeriesLines:names" in static[0].to_record_batch().schema.names
    # Static annotation contexts: the classes at "/", the error classes at "/error".
    roots = {c.entity_path: c for c in chunks if c.entity_path in ("/", "/error")}
    assert all(c.is_static for c in roots.values())
    context = str(roots["/"].to_record_batch().column("AnnotationContext:context").to_pylist())
    assert "negative" in context and "positive" in context
    assert error_context(roots["/error"]) == {i: (n, c) for i, n, c in ERROR_CLASSES}
    # Images: JPEG RGB and the depth picture, metres as a DepthImage, uint8 segmentation.
    for entity in ("/rgb", "/depth"):
        image = next(c for c in chunks if c.entity_path == entity)
        assert "EncodedImage:blob" in image.to_record_batch().schema.names
    metres = next(c for c in chunks if c.entity_path == "/depth/metres").to_record_batch()
    assert metres.column("DepthImage:meter").to_pylist()[0] == [1.0]
    info = next(c for c in chunks if c.entity_path == "/info").to_record_batch()
    assert "inverse: 1 m / z" in str(info.column("TextDocument:text").to_pylist())
    verify(path)


def error_context(chunk) -> dict[int, tuple[str, tuple[int, int, int]]]:
    """{class id: (label, RGB)} of the AnnotationContext logged in `chunk`."""
    (context,) = chunk.to_record_batch().column("AnnotationContext:context").to_pylist()[0]
    out = {}
    for entry in context if isinstance(context, list) else [context]:
        info = entry["class_description"]["info"]
        rgba = info["color"]
        out[info["id"]] = (info["label"], ((rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255))
    return out


def test_embedded_blueprint_has_inputs_and_one_overlay_per_model(tmp_path):
    frames, models, preds, curves = synthetic(n=1)
    path = write_recording(tmp_path / "viz.rrd", models, frames, preds, curves)
    reader = RrdReader(path)
    names, queries = [], []
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            names += [v[0] for v in batch.column("ViewBlueprint:display_name").to_pylist() if v]
        if "ViewContents:query" in batch.schema.names:
            queries += [v for v in batch.column("ViewContents:query").to_pylist() if v]
    assert {"RGB", "Depth", "Ground truth", "luseg", "luseg-λ0", "luseg errors"} <= set(names)
    for m in models:  # each overlay view = RGB + that model's prediction
        assert ["+ /rgb", f"+ /pred/{m.key}"] in queries


def test_sixteen_frames_four_models_stay_small(tmp_path):
    """The size target (JPEG RGB, uint8 maps): 16 frames x 4 models at 128x96 < 1 MB."""
    frames, models, preds, curves = synthetic(n=16, h=96, w=128, labels=("a", "b"))
    models = models_from_labels(["potcrackseg", "clft", "inconseg", "luseg"])
    preds = {m.key: [np.roll(p, k, axis=0) for p in preds["a"]] for k, m in enumerate(models)}
    rows = [{**row, "epoch": e} for e, row in enumerate(curves["a"] * 15, start=1)]  # 60 epochs
    curves = {m.key: rows for m in models}
    path = write_recording(tmp_path / "viz.rrd", models, frames, preds, curves)
    assert 20_000 < path.stat().st_size < 1_000_000


def test_recording_is_deterministic(tmp_path):
    frames, models, preds, curves = synthetic(n=2)
    a = write_recording(tmp_path / "a.rrd", models, frames, preds, curves, rec_id="same")
    b = write_recording(tmp_path / "b.rrd", models, frames, preds, curves, rec_id="same")
    assert RrdReader(a).store().summary() == RrdReader(b).store().summary()


def test_overlay_sheet_size_and_colours(tmp_path):
    frames, models, preds, _ = synthetic(n=3, h=24, w=32)
    path = write_sheet(tmp_path / "sheet.png", frames, models, preds, rows=3, tile_width=64)
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1]
    # 7 columns (RGB, depth, GT, 2 predictions, 2 error maps) of 64 px + 6 gaps; 24 px header, 3 rows
    # of 48 px + 2 gaps, a gap and the legend strip.
    width = 7 * 64 + 6 * SHEET_GAP
    assert image.shape == (24 + 3 * 48 + 2 * 2 + SHEET_GAP + legend_layout(width)[0], width, 3)
    assert sheet_shape(3, 2, (24, 32), 64) == image.shape[:2]
    # GT tile of the first row, at the centre of the negative-obstacle disc (8, 8) -> scaled by 2.
    gt_x = 2 * (64 + 2)
    assert tuple(image[24 + 16, gt_x + 16]) == CLASS_COLORS[1]
    assert tuple(image[24 + 28, gt_x + 44]) == CLASS_COLORS[2]
    # Error tile of the shifted model (last column): its disc moved 3 px right, so the disc's left
    # edge is missed (red) and the area right of it a false alarm (yellow).
    err_x, colors = 6 * (64 + 2), {n: c for _, n, c in ERROR_CLASSES}
    assert tuple(image[24 + 16, err_x + 2 * 5]) == colors["missed obstacle (FN)"]
    assert tuple(image[24 + 16, err_x + 2 * 12]) == colors["false alarm (FP)"]
    with pytest.raises(LusegError):
        write_sheet(tmp_path / "sheet.jpg", frames, models, preds)


def test_depth_tile_shows_a_near_rock_against_the_flat_ground():
    """The depth tile is the network's inverse-depth input: a rock 0.5 m proud of the ground at 5 m
    must differ clearly in colour from the ground beside it (metres on a 2-60 m range did not)."""
    metres, (rows, cols) = ground_with_rock()
    tile = colorize_depth(inverse_depth(metres)).astype(np.float32)
    rock = tile[rows, cols].reshape(-1, 3).mean(0)
    beside = np.concatenate([tile[rows, 18:24], tile[rows, 40:46]], 1).reshape(-1, 3).mean(0)
    assert np.linalg.norm(rock - beside) > 60
    # Flat ground away from the rock and the horizon is one smooth ramp: neighbouring pixels in a row
    # are alike, so the contrast at the rock is structure, not noise.
    row = tile[40, 4:60]
    assert np.abs(np.diff(row, axis=0)).max() < 2
    assert (tile[:8] == 0).all() and (tile[8:] > 0).any(axis=-1).all()  # sky black, ground coloured


def test_sheet_titles_name_the_depth_encoding_and_the_error_maps():
    frames, models, _, _ = synthetic(n=1)
    assert sheet_titles(models, frames) == [
        "RGB", "depth (inverse: 1 m / z)", "ground truth", "luseg", "luseg-λ0", "luseg errors",
        "luseg-λ0 errors",
    ]  # fmt: skip


def test_legend_strip_shows_every_class_and_error_colour():
    frames, models, preds, _ = synthetic(n=2, h=24, w=32)
    image = render_sheet(frames, models, preds, rows=2, tile_width=64)
    height, items = legend_layout(image.shape[1])
    strip = image[-height:]
    swatches = [(x, y, text, color) for x, y, text, color in items if color is not None]
    expected = [entry for _, entries in legend_groups() for entry in entries]
    assert [(t, c) for _, _, t, c in swatches] == expected
    assert {t for t, _ in expected} >= {n for _, n, _ in ERROR_CLASSES} | {"ignore", "background"}
    for x, y, text, color in swatches:  # every swatch is drawn in its colour, inside the strip
        assert (strip[y + 2 : y + 10, x + 2 : x + 10] == color).all(), text
    assert y + 12 <= height and all(x + 12 <= image.shape[1] for x, _, _, _ in swatches)


def test_sheet_columns_use_the_report_table_labels():
    """The sheet titles its model columns as `luseg report` names the rows (the sweep manifest)."""
    models = models_from_runs(select_runs(find_runs(FIXTURE_RUNS / "main")))
    rows = {
        Path(r.path).name: row.label for row in Collection(FIXTURE_RUNS).rows("main")[0] for r in row.runs
    }
    titled = {m.title for m in models}
    assert set(rows.values()) <= titled and len(titled) == len(models)
    frames, _, _, _ = synthetic(n=1)
    assert sheet_titles(models, frames)[3 : 3 + len(models)] == [m.title for m in models]
    assert "LuSeg" in titled and "luseg" not in titled


# --- labels and run discovery -----------------------------------------------------------------------


def test_labels_name_the_distinguishing_overrides():
    plain = resolve("luseg", "smoke", "reference")
    no_cdfm = resolve("luseg", "smoke", "reference", {"model": {"contrastive_weight": 0.0}})
    other = resolve("inconseg", "smoke", "reference")
    improved = resolve("luseg", "smoke", "improved")
    labels = label_configs([plain, no_cdfm, other, improved])
    assert labels == ["luseg", "luseg-λ0", "inconseg", "luseg-improved"]
    # A model the experiments folder does not know: every distinguishing key is named.
    a = {
        "model": {"name": "x", "width": 4},
        "model_config": "nowhere",
        "profile": "p",
        "recipe": "r",
        "seed": 0,
    }
    b = {**a, "model": {"name": "x", "width": 8}, "seed": 1}
    assert label_configs([a, b]) == ["nowhere-width=4", "nowhere-width=8"]
    assert label_configs([a, {**a, "seed": 3}]) == ["nowhere", "nowhere"]  # seeds never distinguish


def fake_run(folder: Path, cfg: dict, done: bool = True) -> Run:
    run = Run(folder)
    run.write_config({"train": {"epochs": 1}, **cfg})  # a run config always records its epochs
    if done:
        run.mark_done()
    return run


def test_find_and_select_runs(tmp_path, capsys):
    base = {"model": {"name": "x", "width": 4}, "model_config": "nowhere", "profile": "p", "recipe": "r"}
    fake_run(tmp_path / "sweep_a" / "x-1", {**base, "seed": 1})
    fake_run(tmp_path / "sweep_a" / "x-0", {**base, "seed": 0})
    fake_run(tmp_path / "sweep_a" / "x-unfinished", {**base, "seed": 2}, done=False)
    fake_run(tmp_path / "sweep_b" / "x-0", {**base, "seed": 0})  # same run in a second sweep
    fake_run(
        tmp_path / "sweep_b" / "y-0", {**base, "model": {"name": "luseg_rgb"}, "model_config": "y", "seed": 0}
    )
    runs = find_runs(tmp_path)
    assert len(runs) == 4 and "1 unfinished" in capsys.readouterr().err
    assert [r.path.name for r in find_runs(tmp_path / "sweep_a")] == ["x-0", "x-1"]
    assert find_runs(tmp_path / "sweep_a" / "x-unfinished")[0].path.name == "x-unfinished"  # a run itself
    selected = select_runs(runs)
    assert [(label, run.path.name) for label, run in selected] == [("y", "y-0"), ("nowhere", "x-0")]
    assert "seeds 0, 1" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    with pytest.raises(LusegError, match="no finished run"):
        find_runs(tmp_path / "empty")
    with pytest.raises(LusegError, match="no such"):
        find_runs(tmp_path / "missing")


# --- end to end: train two tiny models, view their sweep --------------------------------------------


VizTiny = TinyRGBD


try:
    register_model("viz_tiny")(VizTiny)
except LusegError:  # this module imported twice under another name
    pass


def tiny_experiments(root: Path, data_root: Path) -> Path:
    for sub in ("models", "recipes", "profiles"):
        (root / sub).mkdir(parents=True)
    (root / "models" / "viztiny.yaml").write_text(
        "model: {name: viz_tiny, width: 4}\nrecipes: {reference: recipes/viztiny.yaml}\n"
    )
    recipe = {
        "train": {
            "epochs": 1, "batch_size": 4, "precision": "fp32",
            "optimizer": {"name": "sgd", "lr": 0.1, "momentum": 0.9},
            "schedule": {"name": "exponential", "gamma": 0.9},
        },
        "eval": {"batch_size": 4},
        "data": {"depth_mode": "max", "augment": None},
        "seed": 0,
    }  # fmt: skip
    (root / "recipes" / "viztiny.yaml").write_text(yaml.safe_dump(recipe))
    profile = {"data": {"dataset": "lunarseg", "root": str(data_root), "size": [32, 32], "num_workers": 0}}
    (root / "profiles" / "tiny.yaml").write_text(yaml.safe_dump(profile))
    return root


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """runs/<sweep>/: width 4 at 32x32, width 8 at 16x16 (seeds 0 and 1), all trained for one epoch."""
    base = tmp_path_factory.mktemp("viz")
    data = write_toy_dataset(base / "toy", n_train=4, n_val=2, n_test=3, size=(32, 32))
    experiments = tiny_experiments(base / "experiments", data)
    folder = base / "runs" / "main"
    for name, overrides in {
        "a": {},
        "b": {"model": {"width": 8}, "data": {"size": [16, 16]}},
        "c": {"model": {"width": 8}, "data": {"size": [16, 16]}, "seed": 1},
    }.items():
        cfg = resolve("viztiny", "tiny", "reference", overrides, experiments=experiments)
        train(cfg, folder / name, device="cpu", experiments=experiments)
    return folder, data


def test_view_cli_end_to_end(sweep, tmp_path, capsys):
    folder, _ = sweep
    out, sheet = tmp_path / "x.rrd", tmp_path / "sheet.png"
    argv = ["view", str(folder), "--out", str(out), "--frames", "2", "--sheet", str(sheet)]
    assert luseg.cli.main(argv) == 0
    captured = capsys.readouterr()
    assert f"wrote {out} (" in captured.out and "MB)" in captured.out
    assert "seeds 0, 1" in captured.err  # the second width-8 run is left out, and said so
    chunks = chunks_of(out)
    entities = {c.entity_path for c in chunks}
    keys = ["viztiny-width_4-size_32x32", "viztiny-width_8-size_16x16"]
    for k in keys:
        assert {f"/pred/{k}", f"/error/{k}", f"/train/{k}/total", f"/train/{k}/val_mIoU"} <= entities
        assert timeline_values(chunks, f"/pred/{k}", "frame") == [0, 1]
        assert timeline_values(chunks, f"/train/{k}/total", "step") == [1]
    assert timeline_values(chunks, "/rgb", "frame") == [0, 1]
    # The 16x16 model's prediction is shown at the common (largest) size, 32x32.
    seg = next(c for c in chunks if c.entity_path == f"/pred/{keys[1]}" and not c.is_static)
    (fmt,) = seg.to_record_batch().column("SegmentationImage:format").to_pylist()[0]
    assert (fmt["width"], fmt["height"]) == (32, 32)
    # /depth: the picture of the network input; /depth/metres: the metric depth on the viewer's range.
    depth = next(c for c in chunks if c.entity_path == "/depth" and not c.is_static)
    assert "EncodedImage:blob" in depth.to_record_batch().schema.names
    metres = next(c for c in chunks if c.entity_path == "/depth/metres" and not c.is_static)
    names = metres.to_record_batch().schema.names
    assert "DepthImage:meter" in names and "DepthImage:depth_range" not in names
    assert metres.to_record_batch().column("DepthImage:meter").to_pylist()[0] == [1.0]
    info = next(c for c in chunks if c.entity_path == "/info").to_record_batch()
    assert "max: z / image max" in str(info.column("TextDocument:text").to_pylist())  # the runs' mode
    verify(out)
    image = cv2.imread(str(sheet))
    assert image.shape[:2] == sheet_shape(2, 2, (32, 32), 256)


def test_view_refuses_runs_on_other_data(sweep, tmp_path, capsys):
    folder, _ = sweep
    mixed = tmp_path / "mixed"
    shutil.copytree(folder / "a", mixed / "a")
    shutil.copytree(folder / "b", mixed / "b")
    cfg = Run(mixed / "b").read_config()
    cfg["data"]["limit"] = 1  # a different test split
    Run(mixed / "b").write_config(cfg)
    assert luseg.cli.main(["view", str(mixed), "--out", str(tmp_path / "y.rrd")]) == 2
    assert "uses other data" in capsys.readouterr().err
    assert luseg.cli.main(["view", str(folder / "a"), "--out", str(tmp_path / "y.txt")]) == 2
    assert not (tmp_path / "y.rrd").exists()


def test_view_shows_the_input_depth_and_no_metres_when_the_scale_is_unknown(sweep, tmp_path):
    folder, data = sweep
    copy = shutil.copytree(data, tmp_path / "toy8")
    for png in (copy / "depth").glob("*.png"):  # 8-bit depth: LunarSeg knows no metric scale for it
        depth = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(png), (depth // 256).astype(np.uint8))
    out = tmp_path / "z.rrd"
    argv = ["view", str(folder / "a"), "--data", str(copy), "--out", str(out), "--frames", "1"]
    assert luseg.cli.main(argv) == 0
    entities = {c.entity_path for c in chunks_of(out)}
    assert "/depth" in entities and "/depth/metres" not in entities  # no metres to show
    verify(out)
