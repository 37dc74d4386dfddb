"""`luseg view`: every model of a run or sweep side by side in one rerun recording (issue 6 item 5).

Implements DESIGN §3.6 (`viz.rrd`, qualitative predictions) against rerun-sdk 0.41 as described in
tooling spec §1: one `rr.RecordingStream` per recording (no global `rr.init`), `save(path,
default_blueprint=...)` *before* any `log`, JPEG RGB, uint8 segmentation, a capped number of frames.

Entity layout (timeline `frame` = position 0..N-1 of the logged test frames, `step` = training epoch):

    /                      static AnnotationContext: the classes, paper palette (DESIGN §1)
    /rgb                   EncodedImage (JPEG)                                      frame
    /depth                 DepthImage, metres (meter=1.0, turbo) or normalised      frame
    /gt                    SegmentationImage uint8 (255 = ignore)                   frame
    /pred/<model>          SegmentationImage uint8, opacity 0.5 (overlaid on /rgb)  frame
    /error                 static AnnotationContext of the error classes (ERROR_CLASSES)
    /error/<model>         SegmentationImage uint8 of ERROR_CLASSES                 frame
    /metrics/miou/<model>  Scalars: the frame's obstacle mIoU (absent when NaN)     frame
    /info                  TextDocument: frame name, scene, each model's mIoU       frame
    /train/<model>/<term>  Scalars: loss terms, lr, val_mIoU from metrics.jsonl     step

`<model>` is an entity-safe key of the model's readable label (`luseg`, `luseg-λ0`, `inconseg`);
views show the label itself. Error map colours (ERROR_CLASSES): correct black, false negative
(obstacle predicted as background) red, false positive (background predicted as obstacle) yellow,
wrong obstacle class (crater <-> rock) magenta, ignore grey.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from luseg import CLASS_COLORS, CLASS_NAMES, IGNORE_INDEX, NUM_CLASSES
from luseg.errors import LusegError
from luseg.models.registry import display_rank
from luseg.runs import Run, finished_runs, imported_label, model_label, semantic_config

APP_ID = "luseg-view"  # tooling §1.1: alphanumerics, '_ - space [ ] :' only
IGNORE_COLOR = (128, 128, 128)
# The third, small class set of the error maps (its own AnnotationContext at /error).
ERROR_CLASSES = (
    (0, "correct", (0, 0, 0)),
    (1, "false_negative", (230, 25, 25)),
    (2, "false_positive", (255, 225, 25)),
    (3, "wrong_obstacle_class", (240, 50, 230)),
    (4, "ignore", IGNORE_COLOR),
)
FN, FP, WRONG, IGNORED = 1, 2, 3, 4
# Distinct line colours for up to ten models (then they repeat).
MODEL_COLORS = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)  # fmt: skip
DEFAULT_FRAMES = 16
BATCH_BYTES = 4 << 20


# --- data carried into the logging functions -------------------------------------------------------


def entity_key(label: str) -> str:
    """An entity-path part for `label`: word characters and '-' kept (λ too), anything else '_'."""
    return re.sub(r"[^\w\-]", "_", label) or "_"


@dataclass(frozen=True)
class Model:
    """One model of the recording: its readable label, entity key and line colour."""

    label: str
    key: str = ""
    color: tuple[int, int, int] = MODEL_COLORS[0]

    def __post_init__(self) -> None:
        if not self.key:
            object.__setattr__(self, "key", entity_key(self.label))


def models_from_labels(labels: Sequence[str]) -> list[Model]:
    """Models with unique entity keys and one colour each, in the given order."""
    out: list[Model] = []
    used: set[str] = set()
    for i, label in enumerate(labels):
        key = entity_key(label)
        while key in used:
            key += "_"
        used.add(key)
        out.append(Model(label, key, MODEL_COLORS[i % len(MODEL_COLORS)]))
    return out


@dataclass
class Frame:
    """One test frame at display size: rgb uint8 [H,W,3], depth float32 [H,W], gt uint8 [H,W]."""

    rgb: np.ndarray
    depth: np.ndarray
    gt: np.ndarray
    depth_in_metres: bool = True
    name: str = ""
    scene: str = ""


# --- per-pixel helpers ------------------------------------------------------------------------------


def error_map(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """uint8 [H,W] of ERROR_CLASSES ids from class ids `pred` and `gt` (255 = ignore) of the same shape."""
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ in shape")
    gt_obstacle = (gt > 0) & (gt != IGNORE_INDEX)
    out = np.zeros(gt.shape, np.uint8)
    out[gt_obstacle & (pred == 0)] = FN
    out[(gt == 0) & (pred > 0)] = FP
    out[gt_obstacle & (pred > 0) & (pred != gt)] = WRONG
    out[gt == IGNORE_INDEX] = IGNORED
    return out


def frame_miou(pred: np.ndarray, gt: np.ndarray) -> float:
    """The frame's obstacle mIoU (luseg.metrics; NaN when neither obstacle class occurs anywhere).

    Class ids must be 0..NUM_CLASSES-1 in `pred` and additionally 255 (ignore) in `gt`."""
    from luseg.metrics import ConfusionMatrix

    keep = gt != IGNORE_INDEX
    # numpy counts: a 16-frame recording would otherwise spend most of its time in tiny torch calls
    codes = gt[keep].astype(np.int64) * NUM_CLASSES + pred[keep].astype(np.int64)
    matrix = np.bincount(codes, minlength=NUM_CLASSES**2).reshape(NUM_CLASSES, NUM_CLASSES)
    return float(ConfusionMatrix.from_matrix(matrix, IGNORE_INDEX).compute()["mIoU"])


def resize_labels(labels: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of class ids [H,W] to (H, W) (no ids are invented)."""
    from luseg.data.transforms import resize_nearest

    return resize_nearest(np.ascontiguousarray(labels), tuple(size))


# --- the recording ----------------------------------------------------------------------------------


def class_annotations() -> list:
    import rerun as rr

    infos = [
        rr.AnnotationInfo(id=i, label=n, color=c) for i, (n, c) in enumerate(zip(CLASS_NAMES, CLASS_COLORS))
    ]
    return [*infos, rr.AnnotationInfo(id=IGNORE_INDEX, label="ignore", color=IGNORE_COLOR)]


def error_annotations() -> list:
    import rerun as rr

    return [rr.AnnotationInfo(id=i, label=n, color=c) for i, n, c in ERROR_CLASSES]


def make_blueprint(models: Sequence[Model]):
    """Inputs (RGB, depth, GT) in one row; one prediction-over-RGB view per model in a grid; error
    maps and curves (per-frame mIoU, total loss, val mIoU, every term per model) below (tooling §1.3)."""
    import rerun.blueprint as rrb

    inputs = rrb.Horizontal(
        rrb.Spatial2DView(name="RGB", origin="/rgb"),
        rrb.Spatial2DView(name="Depth", origin="/depth"),
        rrb.Spatial2DView(name="Ground truth", origin="/gt"),
        name="Inputs",
    )
    overlays = rrb.Grid(
        *[
            rrb.Spatial2DView(name=m.label, origin="/", contents=["+ /rgb", f"+ /pred/{m.key}"])
            for m in models
        ],
        name="Predictions",
    )
    errors = rrb.Grid(
        *[rrb.Spatial2DView(name=f"{m.label} errors", origin=f"/error/{m.key}") for m in models],
        name="Errors (red FN, yellow FP, magenta wrong class)",
    )
    curves = rrb.Tabs(
        rrb.TimeSeriesView(name="per-frame mIoU (frame)", origin="/metrics/miou"),
        rrb.TimeSeriesView(name="train loss (step)", contents=[f"+ /train/{m.key}/total" for m in models]),
        rrb.TimeSeriesView(name="val mIoU (step)", contents=[f"+ /train/{m.key}/val_mIoU" for m in models]),
        *[rrb.TimeSeriesView(name=f"{m.label} (step)", origin=f"/train/{m.key}") for m in models],
        name="Curves",
    )
    layout = rrb.Vertical(inputs, overlays, rrb.Horizontal(errors, curves), row_shares=[1.0, 2.0, 1.5])
    return rrb.Blueprint(layout, collapse_panels=True)


def recording_id(parts: Sequence[str]) -> str:
    """A deterministic id from what the recording shows (same runs and options -> same id)."""
    return "luseg-view-" + hashlib.sha256("\n".join(parts).encode()).hexdigest()[:12]


def open_recording(path: str | Path | None, models: Sequence[Model], rec_id: str, *, spawn: bool = False):
    """A RecordingStream saving to `path` (or streaming to a spawned viewer) with the blueprint
    embedded *before* anything is logged, and the static annotation contexts and series styles."""
    import rerun as rr

    # Chunks cut by size, never by the 200 ms clock: the file's layout then depends only on what is
    # logged (not on how fast), and larger chunks compress better.
    batcher = rr.ChunkBatcherConfig(flush_tick=3600.0, flush_num_bytes=BATCH_BYTES)
    rec = rr.RecordingStream(APP_ID, recording_id=rec_id, batcher_config=batcher)
    rec.set_log_time_enabled(False)  # content depends only on the inputs
    blueprint = make_blueprint(models)
    if path is not None:
        rec.save(path, default_blueprint=blueprint)
    elif spawn:
        rec.spawn(default_blueprint=blueprint)
    else:
        raise ValueError("open_recording: give a path or spawn=True")
    log_static(rec, models)
    return rec


def log_static(rec, models: Sequence[Model]) -> None:
    """The class AnnotationContext at "/", the error one at "/error", and a line style per mIoU series."""
    import rerun as rr

    rec.log("/", rr.AnnotationContext(class_annotations()), static=True)
    rec.log("/error", rr.AnnotationContext(error_annotations()), static=True)
    for m in models:
        rec.log(
            f"/metrics/miou/{m.key}", rr.SeriesLines(names=m.label, colors=[m.color], widths=2), static=True
        )


def log_frame(
    rec, index: int, frame: Frame, preds: Mapping[str, np.ndarray], labels: Mapping[str, str] | None = None
) -> dict[str, float]:
    """Log frame `index` (timeline `frame`): inputs, every model's prediction (keyed by entity key),
    its error map and mIoU; `labels` maps keys to the names shown in /info. Returns the mIoU per key."""
    import rerun as rr

    rec.set_time("frame", sequence=int(index))
    rec.log("/rgb", rr.Image(frame.rgb, color_model="RGB").compress(jpeg_quality=85))
    depth = np.ascontiguousarray(frame.depth, dtype=np.float32)
    if frame.depth_in_metres:
        rec.log("/depth", rr.DepthImage(depth, meter=1.0, colormap="turbo"))
    else:  # unknown scale: the normalised network input, on a fixed [0, 1] range
        rec.log("/depth", rr.DepthImage(depth, meter=1.0, colormap="turbo", depth_range=(0.0, 1.0)))
    gt = frame.gt.astype(np.uint8)
    rec.log("/gt", rr.SegmentationImage(gt))
    scores: dict[str, float] = {}
    for key, pred in preds.items():
        pred = pred.astype(np.uint8)
        rec.log(f"/pred/{key}", rr.SegmentationImage(pred, opacity=0.5))
        rec.log(f"/error/{key}", rr.SegmentationImage(error_map(pred, gt)))
        scores[key] = frame_miou(pred, gt)
        if math.isfinite(scores[key]):  # a frame without obstacles has no mIoU: leave a gap
            rec.log(f"/metrics/miou/{key}", rr.Scalars(scores[key]))
    shown = {(labels or {}).get(key, key): v for key, v in scores.items()}
    rec.log("/info", rr.TextDocument(_frame_text(frame, shown), media_type="text/markdown"))
    return scores


def _frame_text(frame: Frame, scores: Mapping[str, float]) -> str:
    lines = [f"**{frame.name or 'frame'}**" + (f" (scene {frame.scene})" if frame.scene else ""), ""]
    lines += [f"- {key}: mIoU {_pct(v)}" for key, v in scores.items()]
    return "\n".join(lines)


def _pct(value: float) -> str:
    return f"{100 * value:.1f} %" if math.isfinite(value) else "n/a (no obstacles)"


def curve_points(rows: Sequence[Mapping[str, Any]]) -> dict[str, list[tuple[int, float]]]:
    """metrics.jsonl records -> {term: [(epoch, value)]}: every loss term, lr, val_mIoU (finite only)."""
    series: dict[str, list[tuple[int, float]]] = {}

    def add(term: str, step: int, value: Any) -> None:
        if isinstance(value, int | float) and math.isfinite(value):
            series.setdefault(term, []).append((step, float(value)))

    for n, row in enumerate(rows, start=1):
        step = int(row.get("epoch", n))
        for term, value in (row.get("loss") or {}).items():
            add(str(term), step, value)
        add("lr", step, row.get("lr"))
        add("val_mIoU", step, (row.get("val") or {}).get("mIoU"))
    return series


def log_curves(rec, model: Model, rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Training curves of one model on timeline `step` (= epoch); returns the terms logged."""
    import rerun as rr

    rec.reset_time()  # the curves must not pick up the `frame` timeline
    series = curve_points(rows)
    for term, points in series.items():
        path = f"/train/{model.key}/{term}"
        rec.log(
            path, rr.SeriesLines(names=f"{model.label} {term}", colors=[model.color], widths=2), static=True
        )
        for step, value in points:
            rec.set_time("step", sequence=step)
            rec.log(path, rr.Scalars(value))
    rec.reset_time()
    return list(series)


def write_recording(
    path: str | Path,
    models: Sequence[Model],
    frames: Sequence[Frame],
    preds: Mapping[str, Sequence[np.ndarray]],
    curves: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
    *,
    rec_id: str = "luseg-view",
    progress: bool = False,
) -> Path:
    """Write a complete .rrd: `preds[key]` holds N uint8 [H,W] maps aligned with `frames`; `curves[key]` the
    model's metrics.jsonl rows. The file appears atomically (written beside it, then renamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open_recording(tmp, models, rec_id) as rec:
            _log_all(rec, models, frames, preds, curves, progress)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _log_all(rec, models, frames, preds, curves, progress: bool) -> None:
    from tqdm import tqdm

    for m in models:
        log_curves(rec, m, (curves or {}).get(m.key, []))
    bar = tqdm(frames, desc="log frames", unit="frame", file=sys.stderr, disable=not progress, leave=False)
    for i, frame in enumerate(bar):
        log_frame(rec, i, frame, {m.key: preds[m.key][i] for m in models}, {m.key: m.label for m in models})


# --- the overlay sheet (a picture for the README; the native viewer cannot be screenshot headless) --


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    """Class ids [H,W] -> RGB uint8 in the paper palette (ignore grey)."""
    lut = np.zeros((256, 3), np.uint8)
    lut[: len(CLASS_COLORS)] = CLASS_COLORS
    lut[IGNORE_INDEX] = IGNORE_COLOR
    return lut[labels.astype(np.uint8)]


def colorize_depth(depth: np.ndarray) -> np.ndarray:
    """Depth [H,W] -> RGB uint8 with OpenCV's turbo map scaled to the frame's range; no depth black."""
    valid = depth > 0
    out = np.zeros((*depth.shape, 3), np.uint8)
    if not valid.any():
        return out
    lo, hi = float(depth[valid].min()), float(depth[valid].max())
    scaled = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    rgb = cv2.applyColorMap(np.rint(255 * scaled).astype(np.uint8), cv2.COLORMAP_TURBO)[:, :, ::-1]
    out[valid] = rgb[valid]
    return out


def _ascii(text: str) -> str:
    return text.replace("λ", "lambda").encode("ascii", "replace").decode()


def _put_text(image: np.ndarray, text: str, origin: tuple[int, int], max_width: int) -> None:
    """White text with a dark outline, shrunk to fit `max_width` (OpenCV Hershey fonts are ASCII)."""
    text, scale = _ascii(text), 0.5
    while scale > 0.3 and cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] > max_width:
        scale -= 0.05
    for color, thick in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


SHEET_HEADER, SHEET_GAP = 24, 2


def sheet_shape(n_rows: int, n_models: int, frame_hw: tuple[int, int], tile_width: int) -> tuple[int, int]:
    """(height, width) of `render_sheet`'s image."""
    tile_h = max(1, round(frame_hw[0] * tile_width / frame_hw[1]))
    cols = 3 + n_models
    height = SHEET_HEADER + n_rows * tile_h + (n_rows - 1) * SHEET_GAP
    return height, cols * tile_width + (cols - 1) * SHEET_GAP


def render_sheet(
    frames: Sequence[Frame],
    models: Sequence[Model],
    preds: Mapping[str, Sequence[np.ndarray]],
    *,
    rows: int = 4,
    tile_width: int = 256,
) -> np.ndarray:
    """RGB uint8 sheet: a header, then per frame RGB | depth | GT | each model's prediction over RGB."""
    from luseg.evaluation.predict import overlay

    chosen = _spread(len(frames), rows)
    height, width = sheet_shape(len(chosen), len(models), frames[0].gt.shape, tile_width)
    tile_h = (height - SHEET_HEADER - (len(chosen) - 1) * SHEET_GAP) // len(chosen)
    sheet = np.full((height, width, 3), 255, np.uint8)
    titles = ["RGB", "depth", "ground truth", *[m.label for m in models]]
    for c, title in enumerate(titles):
        x = c * (tile_width + SHEET_GAP)
        sheet[:SHEET_HEADER, x : x + tile_width] = 40
        _put_text(sheet, title, (x + 4, SHEET_HEADER - 7), tile_width - 8)
    for r, i in enumerate(chosen):
        f = frames[i]
        tiles = [f.rgb, colorize_depth(f.depth), colorize_labels(f.gt)]
        tiles += [overlay(f.rgb, resize_labels(preds[m.key][i], f.gt.shape)) for m in models]
        y = SHEET_HEADER + r * (tile_h + SHEET_GAP)
        for c, tile in enumerate(tiles):
            x = c * (tile_width + SHEET_GAP)
            sheet[y : y + tile_h, x : x + tile_width] = cv2.resize(
                tile, (tile_width, tile_h), interpolation=cv2.INTER_NEAREST
            )
        if f.name:
            _put_text(sheet, f.name, (4, y + 16), tile_width - 8)
    return sheet


def _spread(n: int, k: int) -> list[int]:
    """Up to `k` indices spread evenly over range(n), first and last included."""
    if n <= 0:
        raise LusegError("no frames to show")
    return sorted({int(v) for v in np.rint(np.linspace(0, n - 1, min(k, n)))})


def write_sheet(path: str | Path, frames, models, preds, *, rows: int = 4, tile_width: int = 256) -> Path:
    from luseg.evaluation.predict import write_png

    write_png(Path(path), render_sheet(frames, models, preds, rows=rows, tile_width=tile_width))
    return Path(path)


# --- runs -> models ---------------------------------------------------------------------------------


def find_runs(path: str | Path) -> list[Run]:
    """A run folder itself, or the finished (DONE) runs of a sweep folder or a runs root of sweeps."""
    done, unfinished = finished_runs(path)
    if not done:
        raise LusegError(
            f"{path}: no finished run (a folder with config.yaml and DONE) in it or one level below"
        )
    if unfinished:
        _note(f"{unfinished} unfinished run(s) under {path} left out (no DONE)")
    return done


def _note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr)


LABEL_IGNORED = ("seed", "profile", "recipe", "model_config")


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in d.items():
        if isinstance(value, Mapping) and value:
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = json.dumps(value, sort_keys=True, default=str)
    return out


def _label_view(cfg: Mapping[str, Any]) -> dict[str, str]:
    """The flattened semantic config without the keys that never name a variant (seed, …)."""
    flat = _flatten(semantic_config(cfg))
    flat = {k: v for k, v in flat.items() if k not in LABEL_IGNORED}
    flat["recipe"] = json.dumps(cfg.get("recipe"))
    flat["profile"] = json.dumps(cfg.get("profile"))
    return flat


def _default_view(cfg: Mapping[str, Any]) -> dict[str, str] | None:
    """The same view of the plain resolved config (no overrides), if experiments/ still resolves it."""
    from luseg.config import resolve

    try:
        # The run's own recipe, so keys a recipe sets (augmentation, lr) do not count as overrides.
        plain = resolve(str(cfg["model_config"]), str(cfg["profile"]), str(cfg["recipe"]))
    except (LusegError, KeyError):
        return None
    view = _label_view(plain)
    view["recipe"] = json.dumps("reference")
    view.pop("profile")
    return view


def _format_part(key: str, raw: str) -> str:
    value = json.loads(raw)
    if isinstance(value, float):
        text = f"{value:g}"
    elif isinstance(value, list):
        text = "x".join(str(v) for v in value)
    elif value is None:
        text = "none"
    else:
        text = str(value).lower() if isinstance(value, bool) else str(value)
    leaf = key.rsplit(".", 1)[-1]
    if leaf == "contrastive_weight":
        return f"λ{text}"
    if key in ("recipe", "profile"):
        return text
    return f"{leaf}={text}"


def label_configs(cfgs: Sequence[Mapping[str, Any]]) -> list[str]:
    """Readable labels: the model name plus the keys that distinguish runs of the same model.

    A key is shown for a run only where it differs from the plain resolved config of that model
    (`luseg` vs `luseg-λ0`); where the experiments folder cannot resolve it, every distinguishing key
    is shown. Seeds never distinguish (see `select_runs`).
    """
    bases = [imported_label(c) or model_label(c) for c in cfgs]
    labels = list(bases)
    views = [_label_view(c) for c in cfgs]
    for base in sorted(set(bases)):
        members = [i for i, b in enumerate(bases) if b == base]
        keys = sorted({k for i in members for k in views[i]}, key=_key_order)
        varying = [k for k in keys if len({views[i].get(k) for i in members}) > 1]
        for i in members:
            default = _default_view(cfgs[i]) if varying else None
            parts = [
                _format_part(k, views[i].get(k, "null"))
                for k in varying
                if default is None or views[i].get(k, "null") != default.get(k, "null")
            ]
            labels[i] = "-".join([base, *parts])
    return labels


def _key_order(key: str) -> tuple[int, str]:
    return ({"recipe": 0, "profile": 1}.get(key, 3 if not key.startswith("model.") else 2), key)


def select_runs(runs: Sequence[Run]) -> list[tuple[str, Run]]:
    """(label, run) per model, in the paper's order: one run per label (the lowest seed; said so)."""
    cfgs = [r.read_config() for r in runs]
    by_id: dict[str, int] = {}
    for i, cfg in enumerate(cfgs):  # the same run id in two sweeps is the same run
        by_id.setdefault(json.dumps(semantic_config(cfg), sort_keys=True, default=str), i)
    keep = sorted(by_id.values())
    labels = label_configs([cfgs[i] for i in keep])
    chosen: dict[str, list[int]] = {}
    for label, i in zip(labels, keep):
        chosen.setdefault(label, []).append(i)
    out = []
    for label, members in chosen.items():
        members.sort(key=lambda i: (_seed(cfgs[i]), str(runs[i].path)))
        if len(members) > 1:
            seeds = ", ".join(str(_seed(cfgs[i])) for i in members)
            _note(
                f"{label}: {len(members)} runs (seeds {seeds}); showing the first, seed {_seed(cfgs[members[0]])}"
            )
        out.append((label, runs[members[0]], cfgs[members[0]]))
    out.sort(key=lambda t: (_model_rank(t[2]), t[0]))
    return [(label, run) for label, run, _ in out]


def _seed(cfg: Mapping[str, Any]) -> int:
    try:
        return int(cfg.get("seed", 0))
    except (TypeError, ValueError):
        return 0


def _model_rank(cfg: Mapping[str, Any]) -> tuple[int, str]:
    return display_rank(str((cfg.get("model") or {}).get("name")))


# --- runs -> frames and predictions ----------------------------------------------------------------


def _data_cfg(cfg: Mapping[str, Any], data_root: str | None) -> dict[str, Any]:
    data = dict(cfg.get("data") or {})
    if data_root:
        data["root"] = str(data_root)
    data.pop("augment", None)
    return data


def display_size(cfgs: Sequence[Mapping[str, Any]]) -> list[int] | None:
    """The common display size: the largest input size (by area); None (stored size) if any run uses it."""
    sizes = [(c.get("data") or {}).get("size") for c in cfgs]
    if any(s is None for s in sizes):
        return None
    return list(max(sizes, key=lambda s: int(s[0]) * int(s[1])))


def check_same_data(runs: Sequence[tuple[str, Run]], datasets: Sequence[Any]) -> None:
    """All models must be scored on the same samples of the same dataset."""
    first_label, first = runs[0][0], datasets[0]
    for (label, run), ds in zip(runs[1:], datasets[1:]):
        if ds.dataset_name != first.dataset_name or list(ds.names) != list(first.names):
            raise LusegError(
                f"{run.path}: run {label!r} uses other data than {first_label!r} "
                f"({ds.dataset_name} {ds.split}, {len(ds)} samples vs {first.dataset_name}, {len(first)}); "
                "view runs of one dataset/split together"
            )


def frame_indices(n: int, frames: int) -> list[int]:
    """`frames` sample indices spread evenly over a split of `n` (all of them if fewer)."""
    if frames < 1:
        raise LusegError(f"--frames {frames}: must be at least 1")
    return _spread(n, frames)


def load_frames(dataset, indices: Sequence[int]) -> list[Frame]:
    """Frames at the dataset's (display) size: RGB uint8, depth in metres if known, else normalised."""
    out = []
    for i in indices:
        item = dataset[i]
        rgb = np.rint(item["rgb"].numpy().transpose(1, 2, 0) * 255).astype(np.uint8)
        label = item["label"].numpy().astype(np.uint8)
        metres = dataset.depth_metres(i)
        if metres is not None:
            depth = resize_labels(metres, label.shape)  # nearest: no depth values invented
        else:
            depth = item["depth"][0].numpy()
        out.append(
            Frame(rgb, depth.astype(np.float32), label, metres is not None, item["name"], item["scene"])
        )
    return out


def predict(run: Run, dataset, indices: Sequence[int], *, checkpoint: str, device, label: str) -> np.ndarray:
    """uint8 [N,h,w] predictions (argmax of the logits) of a run's checkpoint on `indices`."""
    import torch
    from tqdm import tqdm

    from luseg.data import collate
    from luseg.evaluation.evaluate import load_run_model, prepare_for_inference

    model, cfg, _ = load_run_model(run, checkpoint, device)
    infer = prepare_for_inference(model, "fp32")
    batch_size = max(1, int((cfg.get("eval") or {}).get("batch_size") or 1))
    if dataset.size is None:  # stored sizes may differ from frame to frame: they cannot be stacked
        batch_size = 1
    chunks = [indices[i : i + batch_size] for i in range(0, len(indices), batch_size)]
    out = []
    for chunk in tqdm(chunks, desc=f"predict {label}", file=sys.stderr, leave=False, unit="batch"):
        logits = infer(collate([dataset[i] for i in chunk]))
        out.append(logits.argmax(1).to(torch.uint8).cpu().numpy())
    del model
    return np.concatenate(out)


def view(
    target: str | Path,
    out: str | Path | None = None,
    *,
    frames: int = DEFAULT_FRAMES,
    split: str = "test",
    checkpoint: str = "best",
    data_root: str | None = None,
    device: str | None = None,
    sheet: str | Path | None = None,
    spawn: bool = True,
) -> dict[str, Any]:
    """Predict with every model of `target` on `frames` frames of `split`, then write `out` (.rrd),
    spawn the viewer (no `out`, `spawn`), and/or write the overlay `sheet` (.png)."""
    from luseg.data import build_dataset
    from luseg.distributed import pick_device

    if out is not None and Path(out).suffix != ".rrd":
        raise LusegError(f"{out}: the recording must be a .rrd file")
    if sheet is not None and Path(sheet).suffix.lower() != ".png":
        raise LusegError(f"{sheet}: the sheet must be a .png file")
    selected = select_runs(find_runs(target))
    cfgs = [run.read_config() for _, run in selected]
    datasets = [build_dataset(_data_cfg(c, data_root), split, train=False) for c in cfgs]
    check_same_data(selected, datasets)
    indices = frame_indices(len(datasets[0]), frames)
    shown = build_dataset({**_data_cfg(cfgs[0], data_root), "size": display_size(cfgs)}, split, train=False)
    frame_list = load_frames(shown, indices)
    models = models_from_labels([label for label, _ in selected])
    dev = pick_device(device)
    preds = {}
    for m, (_, run), ds in zip(models, selected, datasets):
        raw = predict(run, ds, indices, checkpoint=checkpoint, device=dev, label=m.label)
        preds[m.key] = [resize_labels(p, f.gt.shape) for p, f in zip(raw, frame_list)]
    curves = {m.key: run.read_metrics() for m, (_, run) in zip(models, selected)}
    rec_id = recording_id([*(str(r.path.resolve()) for _, r in selected), split, checkpoint, str(indices)])
    result: dict[str, Any] = {
        "models": [m.label for m in models],
        "frames": len(indices),
        "recording_id": rec_id,
    }
    if out is not None:
        result["out"] = write_recording(out, models, frame_list, preds, curves, rec_id=rec_id, progress=True)
    elif spawn and sheet is None:
        with open_recording(None, models, rec_id, spawn=True) as rec:
            _log_all(rec, models, frame_list, preds, curves, progress=True)
    if sheet is not None:
        result["sheet"] = write_sheet(sheet, frame_list, models, preds)
    return result


# --- command line ----------------------------------------------------------------------------------


def _cmd_view(args: argparse.Namespace) -> int:
    result = view(
        args.target, args.out, frames=args.frames, split=args.split, checkpoint=args.checkpoint,
        data_root=args.data, device=args.device, sheet=args.sheet,
    )  # fmt: skip
    print(f"models: {', '.join(result['models'])} ({result['frames']} frames of {args.split})")
    for key in ("out", "sheet"):
        if key in result:
            size = Path(result[key]).stat().st_size
            print(f"wrote {result[key]} ({size / 1e6:.2f} MB)")
    if "out" in result:
        print(f"open it with: rerun {result['out']}")
    return 0


def register(commands) -> None:
    p = commands.add(
        "view",
        _cmd_view,
        "show every model of a run or sweep side by side in rerun (spawns the viewer, or --out FILE.rrd)",
    )
    p.add_argument(
        "target", type=Path, metavar="RUN_OR_SWEEP", help="a run folder, a sweep folder or a runs root"
    )
    p.add_argument("--out", type=Path, default=None, help="write this .rrd instead of spawning the viewer")
    p.add_argument(
        "--frames", type=int, default=DEFAULT_FRAMES, help=f"frames to log (default {DEFAULT_FRAMES})"
    )
    p.add_argument("--split", default="test", help="split file stem (default: test)")
    p.add_argument("--checkpoint", choices=("best", "last"), default="best")
    p.add_argument("--data", default=None, help="dataset root, if it moved since training")
    p.add_argument("--device", default=None, help="cpu, cuda (default: a GPU if there is one)")
    p.add_argument(
        "--sheet", type=Path, default=None, help="also write an overlay sheet PNG (for the README)"
    )
