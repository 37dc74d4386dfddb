"""The overlay sheet: one PNG of a few frames, RGB | depth | GT | each model's prediction over RGB.

A picture for the README and for quick looks: the native rerun viewer cannot be screenshot headless.
Colours are the paper palette (DESIGN §1), ignore grey, depth in OpenCV's turbo map.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from luseg import CLASS_COLORS, IGNORE_INDEX
from luseg.viz.error_map import IGNORE_COLOR
from luseg.viz.frames import Frame, resize_labels, spread
from luseg.viz.selection import Model

SHEET_HEADER, SHEET_GAP = 24, 2


# --- tiles -----------------------------------------------------------------------------------------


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


# --- the sheet -------------------------------------------------------------------------------------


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

    chosen = spread(len(frames), rows)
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


def write_sheet(
    path: str | Path,
    frames: Sequence[Frame],
    models: Sequence[Model],
    preds: Mapping[str, Sequence[np.ndarray]],
    *,
    rows: int = 4,
    tile_width: int = 256,
) -> Path:
    """`render_sheet` written as a PNG at `path`."""
    from luseg.evaluation.predict import write_png

    write_png(Path(path), render_sheet(frames, models, preds, rows=rows, tile_width=tile_width))
    return Path(path)
