"""The rerun recording of a view: entity layout, blueprint, frames, training curves, the .rrd file.

Written against rerun-sdk 0.41: one `rr.RecordingStream` per recording (no global `rr.init`, so two
recordings never share state), `save(path, default_blueprint=...)` *before* any `log` (the blueprint
must lead the file), JPEG RGB, uint8 segmentation, a capped number of frames (the file stays small).

Entity layout (timeline `frame` = position 0..N-1 of the logged test frames, `step` = training epoch):

    /                      static AnnotationContext: the classes, paper palette
    /rgb                   EncodedImage (JPEG)                                      frame
    /depth                 EncodedImage (JPEG): the normalised network input, viridis frame
    /depth/metres          DepthImage in metres (meter=1.0), where the scale is known frame
    /gt                    SegmentationImage uint8 (255 = ignore)                   frame
    /pred/<model>          SegmentationImage uint8, opacity 0.5 (overlaid on /rgb)  frame
    /error                 static AnnotationContext of the error classes (ERROR_CLASSES):
                           the viewer names each error colour (missed obstacle, false alarm, ...)
    /error/<model>         SegmentationImage uint8 of ERROR_CLASSES                 frame
    /metrics/miou/<model>  Scalars: the frame's obstacle mIoU (absent when NaN)     frame
    /info                  TextDocument: frame name, scene, each model's mIoU       frame
    /train/<model>/<term>  Scalars: loss terms, lr, val_mIoU from metrics.jsonl     step

`<model>` is the entity key of the model's label (`Model.key`: `luseg`, `luseg-λ0`, `inconseg`);
views and series show its table title (`Model.title`).

The depth view shows what the network reads, the same picture as the sheet's depth tile
(`luseg.viz.sheet.colorize_depth`): depth in metres on the viewer's own range spends the colours on the
1-60 m far field, and the 2-10 m ground where craters and rocks are comes out one flat colour. The
metric depth stays in /depth/metres (its own view, hover gives metres).
"""

from __future__ import annotations

import hashlib
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from luseg import CLASS_COLORS, CLASS_NAMES, IGNORE_INDEX
from luseg.viz.error_map import ERROR_CLASSES, IGNORE_COLOR, error_map, frame_miou
from luseg.viz.frames import Frame
from luseg.viz.selection import Model
from luseg.viz.sheet import colorize_depth

if TYPE_CHECKING:  # rerun is imported where it is used: `luseg --help` stays fast
    import rerun as rr
    import rerun.blueprint as rrb

APP_ID = "luseg-view"  # rerun application ids: alphanumerics, '_ - space [ ] :' only
BATCH_BYTES = 4 << 20


# --- static parts: annotation contexts and the blueprint ---------------------------------------------


def class_annotations() -> list[rr.AnnotationInfo]:
    import rerun as rr

    infos = [
        rr.AnnotationInfo(id=i, label=n, color=c) for i, (n, c) in enumerate(zip(CLASS_NAMES, CLASS_COLORS))
    ]
    return [*infos, rr.AnnotationInfo(id=IGNORE_INDEX, label="ignore", color=IGNORE_COLOR)]


def error_annotations() -> list[rr.AnnotationInfo]:
    import rerun as rr

    return [rr.AnnotationInfo(id=i, label=n, color=c) for i, n, c in ERROR_CLASSES]


def make_blueprint(models: Sequence[Model]) -> rrb.Blueprint:
    """Inputs (RGB, depth as the network reads it / in metres, GT) in one row; one prediction-over-RGB
    view per model in a grid; error maps and curves (per-frame mIoU, total loss, val mIoU, every term
    per model) below."""
    import rerun.blueprint as rrb

    depth = rrb.Tabs(
        # "+ /depth" alone: the default "$origin/**" would draw /depth/metres over the input picture
        rrb.Spatial2DView(name="Depth", origin="/depth", contents=["+ /depth"]),
        rrb.Spatial2DView(name="Depth (m)", origin="/depth/metres"),
        name="Depth",
    )
    inputs = rrb.Horizontal(
        rrb.Spatial2DView(name="RGB", origin="/rgb"),
        depth,
        rrb.Spatial2DView(name="Ground truth", origin="/gt"),
        name="Inputs",
    )
    overlays = rrb.Grid(
        *[
            rrb.Spatial2DView(name=m.title, origin="/", contents=["+ /rgb", f"+ /pred/{m.key}"])
            for m in models
        ],
        name="Predictions",
    )
    errors = rrb.Grid(
        *[rrb.Spatial2DView(name=f"{m.title} errors", origin=f"/error/{m.key}") for m in models],
        name="Errors (red missed, yellow false alarm, magenta wrong class)",
    )
    curves = rrb.Tabs(
        rrb.TimeSeriesView(name="per-frame mIoU (frame)", origin="/metrics/miou"),
        rrb.TimeSeriesView(name="train loss (step)", contents=[f"+ /train/{m.key}/total" for m in models]),
        rrb.TimeSeriesView(name="val mIoU (step)", contents=[f"+ /train/{m.key}/val_mIoU" for m in models]),
        *[rrb.TimeSeriesView(name=f"{m.title} (step)", origin=f"/train/{m.key}") for m in models],
        name="Curves",
    )
    layout = rrb.Vertical(inputs, overlays, rrb.Horizontal(errors, curves), row_shares=[1.0, 2.0, 1.5])
    return rrb.Blueprint(layout, collapse_panels=True)


# --- the stream ------------------------------------------------------------------------------------


def recording_id(parts: Sequence[str]) -> str:
    """A deterministic id from what the recording shows (same runs and options -> same id)."""
    return "luseg-view-" + hashlib.sha256("\n".join(parts).encode()).hexdigest()[:12]


def open_recording(
    path: str | Path | None, models: Sequence[Model], rec_id: str, *, spawn: bool = False
) -> rr.RecordingStream:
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


def log_static(rec: rr.RecordingStream, models: Sequence[Model]) -> None:
    """The class AnnotationContext at "/", the error one at "/error", and a line style per mIoU series."""
    import rerun as rr

    rec.log("/", rr.AnnotationContext(class_annotations()), static=True)
    rec.log("/error", rr.AnnotationContext(error_annotations()), static=True)
    for m in models:
        rec.log(
            f"/metrics/miou/{m.key}", rr.SeriesLines(names=m.title, colors=[m.color], widths=2), static=True
        )


# --- one frame (timeline `frame`) --------------------------------------------------------------------


def log_frame(
    rec: rr.RecordingStream,
    index: int,
    frame: Frame,
    preds: Mapping[str, np.ndarray],
    labels: Mapping[str, str] | None = None,
) -> dict[str, float]:
    """Log frame `index` (timeline `frame`): inputs, every model's prediction (keyed by entity key),
    its error map and mIoU; `labels` maps keys to the names shown in /info. Returns the mIoU per key."""
    import rerun as rr

    rec.set_time("frame", sequence=int(index))
    rec.log("/rgb", rr.Image(frame.rgb, color_model="RGB").compress(jpeg_quality=85))
    log_depth(rec, frame)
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


def log_depth(rec: rr.RecordingStream, frame: Frame) -> None:
    """/depth: the colourised network input (as on the sheet); /depth/metres where the scale is known."""
    import rerun as rr

    picture = np.ascontiguousarray(colorize_depth(frame.depth))
    rec.log("/depth", rr.Image(picture, color_model="RGB").compress(jpeg_quality=90))
    if frame.metres is not None:
        metres = np.ascontiguousarray(frame.metres, dtype=np.float32)
        rec.log("/depth/metres", rr.DepthImage(metres, meter=1.0, colormap="turbo"))


def _frame_text(frame: Frame, scores: Mapping[str, float]) -> str:
    lines = [f"**{frame.name or 'frame'}**" + (f" (scene {frame.scene})" if frame.scene else ""), ""]
    if frame.encoding:
        lines += [f"depth shown as the network reads it ({frame.encoding})", ""]
    lines += [f"- {key}: mIoU {_pct(v)}" for key, v in scores.items()]
    return "\n".join(lines)


def _pct(value: float) -> str:
    return f"{100 * value:.1f} %" if math.isfinite(value) else "n/a (no obstacles)"


# --- training curves (timeline `step`) ---------------------------------------------------------------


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


def log_curves(rec: rr.RecordingStream, model: Model, rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Training curves of one model on timeline `step` (= epoch); returns the terms logged."""
    import rerun as rr

    rec.reset_time()  # the curves must not pick up the `frame` timeline
    series = curve_points(rows)
    for term, points in series.items():
        path = f"/train/{model.key}/{term}"
        rec.log(
            path, rr.SeriesLines(names=f"{model.title} {term}", colors=[model.color], widths=2), static=True
        )
        for step, value in points:
            rec.set_time("step", sequence=step)
            rec.log(path, rr.Scalars(value))
    rec.reset_time()
    return list(series)


# --- a whole recording ------------------------------------------------------------------------------


def log_all(
    rec: rr.RecordingStream,
    models: Sequence[Model],
    frames: Sequence[Frame],
    preds: Mapping[str, Sequence[np.ndarray]],
    curves: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
    *,
    progress: bool = False,
) -> None:
    """Every model's curves, then every frame with every model's prediction (see `write_recording`)."""
    from tqdm import tqdm

    for m in models:
        log_curves(rec, m, (curves or {}).get(m.key, []))
    bar = tqdm(frames, desc="log frames", unit="frame", file=sys.stderr, disable=not progress, leave=False)
    for i, frame in enumerate(bar):
        log_frame(rec, i, frame, {m.key: preds[m.key][i] for m in models}, {m.key: m.title for m in models})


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
            log_all(rec, models, frames, preds, curves, progress=progress)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
