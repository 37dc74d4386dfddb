"""The overlay sheet: one PNG of a few frames, for the README and quick looks (the native rerun viewer
cannot be screenshot headless).

Columns: RGB | depth | ground truth | each model's prediction over RGB | each model's error map; a
legend strip below names the class and error colours. Models are titled as the report's tables name
them (`Model.title`). Classes are in the paper palette, ignore grey, errors in the colours of
`luseg.viz.error_map`.

The depth tile shows what the network reads: the normalised depth of the first run's
`data.depth_mode` (the column title says which), coloured on the fixed range [0, 1] of a perceptual
map (viridis) and shaded by its local relief (`colorize_depth`), no depth (sky) black. Metres on a
per-frame range would spend the colours on the far field and leave the near ground, where the
obstacles are, one flat colour.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from luseg import CLASS_COLORS, CLASS_NAMES, IGNORE_INDEX
from luseg.viz.error_map import ERROR_CLASSES, IGNORE_COLOR, error_map
from luseg.viz.frames import Frame, resize_labels, spread
from luseg.viz.selection import Model

SHEET_HEADER, SHEET_GAP = 24, 2
# The legend strip: one line per LEGEND_LINE px, swatches of LEGEND_SWATCH px, text at LEGEND_SCALE.
LEGEND_LINE, LEGEND_SWATCH, LEGEND_SCALE, LEGEND_PAD = 18, 12, 0.4, 6
STRIP_GREY = 40  # header and legend background: white text and every swatch colour stand out on it
# Depth relief: Gaussian of width/RELIEF_WIDTHS px; RELIEF_FULL input units of relief give the full
# RELIEF_MIX towards white or black (0.02 = a rock face 0.5 m proud of the ground at 5 m, inverse depth).
RELIEF_WIDTHS, RELIEF_FULL, RELIEF_MIX = 40, 0.02, 0.7
OBSTACLE_WORDS = {"negative": "negative obstacle (crater)", "positive": "positive obstacle (rock)"}
Color = tuple[int, int, int]


# --- tiles -----------------------------------------------------------------------------------------


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    """Class ids [H,W] -> RGB uint8 in the paper palette (ignore grey)."""
    lut = np.zeros((256, 3), np.uint8)
    lut[: len(CLASS_COLORS)] = CLASS_COLORS
    lut[IGNORE_INDEX] = IGNORE_COLOR
    return lut[labels.astype(np.uint8)]


def colorize_errors(errors: np.ndarray) -> np.ndarray:
    """Error class ids [H,W] (`error_map`) -> RGB uint8 in the colours of ERROR_CLASSES."""
    lut = np.zeros((256, 3), np.uint8)
    for i, _, color in ERROR_CLASSES:
        lut[i] = color
    return lut[errors.astype(np.uint8)]


def depth_relief(depth: np.ndarray) -> np.ndarray:
    """How much each pixel's input value stands above (> 0) or below its neighbourhood: the value minus
    its Gaussian mean over valid pixels only (sky zeros would otherwise bleed into the horizon)."""
    valid = (depth > 0).astype(np.float32)
    sigma = max(1.5, depth.shape[1] / RELIEF_WIDTHS)
    num = cv2.GaussianBlur(depth.astype(np.float32) * valid, (0, 0), sigma)
    den = cv2.GaussianBlur(valid, (0, 0), sigma)
    return (depth - num / np.maximum(den, 1e-6)) * valid


def colorize_depth(depth: np.ndarray) -> np.ndarray:
    """Normalised depth [H,W] (the network input, 0 = none) -> RGB uint8; no depth black.

    The colour is the value itself, viridis over the fixed range [0, 1], so a colour means the same
    input in every frame and model. The ground's smooth trend fills most of that range, so a rock or a
    crater rim changes the colour by a few steps only: brightness adds the value's local relief
    (`depth_relief`), lighter where the input stands above its surroundings, darker below. Under
    `inverse` depth a flat ground is linear in the image row and has no relief, so what lights up is
    what sticks out (rocks bright, crater floors dark)."""
    scaled = np.rint(255 * np.clip(depth, 0.0, 1.0)).astype(np.uint8)
    rgb = cv2.applyColorMap(scaled, cv2.COLORMAP_VIRIDIS)[:, :, ::-1].astype(np.float32)
    shade = (RELIEF_MIX * np.clip(depth_relief(depth) / RELIEF_FULL, -1.0, 1.0))[..., None]
    rgb = np.where(shade > 0, rgb + shade * (255 - rgb), rgb * (1 + shade))
    return np.where((depth > 0)[..., None], np.rint(rgb), 0).astype(np.uint8)


def _ascii(text: str) -> str:
    return text.replace("λ", "lambda").encode("ascii", "replace").decode()


def _put_text(
    image: np.ndarray, text: str, origin: tuple[int, int], max_width: int, scale: float = 0.5
) -> None:
    """White text with a dark outline, shrunk to fit `max_width` (OpenCV Hershey fonts are ASCII)."""
    text = _ascii(text)
    while scale > 0.3 and _text_width(text, scale) > max_width:
        scale -= 0.05
    for color, thick in (((0, 0, 0), 3), ((255, 255, 255), 1)):
        cv2.putText(image, text, origin, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thick, cv2.LINE_AA)


def _text_width(text: str, scale: float) -> int:
    return cv2.getTextSize(_ascii(text), cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]


# --- the legend strip ------------------------------------------------------------------------------


def legend_groups() -> list[tuple[str, list[tuple[str, Color]]]]:
    """(group title, [(meaning, colour)]): the class colours (GT and predictions), then the errors."""
    classes = [(OBSTACLE_WORDS.get(n, n), tuple(c)) for n, c in zip(CLASS_NAMES, CLASS_COLORS)]
    classes.append(("ignore", IGNORE_COLOR))
    errors = [(name, tuple(color)) for _, name, color in ERROR_CLASSES]
    return [("classes:", classes), ("errors:", errors)]


def legend_layout(width: int) -> tuple[int, list[tuple[int, int, str, Color | None]]]:
    """(strip height, [(x, line top, text, swatch colour or None for a group title)]) for a strip
    `width` px wide: entries flow left to right and wrap; each group starts a line."""
    items: list[tuple[int, int, str, Color | None]] = []
    y = LEGEND_PAD
    for title, entries in legend_groups():
        items.append((LEGEND_PAD, y, title, None))
        x = LEGEND_PAD + _text_width(title, LEGEND_SCALE) + 8
        for text, color in entries:
            span = LEGEND_SWATCH + 4 + _text_width(text, LEGEND_SCALE)
            if x + span > width - LEGEND_PAD and x > LEGEND_PAD:
                x, y = LEGEND_PAD + 8, y + LEGEND_LINE
            items.append((x, y, text, color))
            x += span + 12
        y += LEGEND_LINE
    return y + LEGEND_PAD - (LEGEND_LINE - LEGEND_SWATCH), items


def draw_legend(width: int) -> np.ndarray:
    """The legend strip, RGB uint8 [h, width, 3]: swatch (white-framed: black is a colour here) + text."""
    height, items = legend_layout(width)
    strip = np.full((height, width, 3), STRIP_GREY, np.uint8)
    for x, y, text, color in items:
        if color is None:
            _put_text(strip, text, (x, y + LEGEND_SWATCH - 1), width, LEGEND_SCALE)
            continue
        cv2.rectangle(strip, (x - 1, y - 1), (x + LEGEND_SWATCH, y + LEGEND_SWATCH), (255, 255, 255), 1)
        strip[y : y + LEGEND_SWATCH, x : x + LEGEND_SWATCH] = color
        _put_text(strip, text, (x + LEGEND_SWATCH + 4, y + LEGEND_SWATCH - 1), width, LEGEND_SCALE)
    return strip


# --- the sheet -------------------------------------------------------------------------------------


def _tile_height(frame_hw: tuple[int, int], tile_width: int) -> int:
    return max(1, round(frame_hw[0] * tile_width / frame_hw[1]))


def sheet_shape(n_rows: int, n_models: int, frame_hw: tuple[int, int], tile_width: int) -> tuple[int, int]:
    """(height, width) of `render_sheet`'s image: header, rows, legend strip."""
    cols = 3 + 2 * n_models
    width = cols * tile_width + (cols - 1) * SHEET_GAP
    rows = n_rows * _tile_height(frame_hw, tile_width) + (n_rows - 1) * SHEET_GAP
    return SHEET_HEADER + rows + SHEET_GAP + legend_layout(width)[0], width


def sheet_titles(models: Sequence[Model], frames: Sequence[Frame]) -> list[str]:
    """The column titles: inputs (the depth title names its encoding), predictions, error maps."""
    encoding = frames[0].encoding if frames else ""
    depth = f"depth ({encoding})" if encoding else "depth"
    return ["RGB", depth, "ground truth", *[m.title for m in models], *[f"{m.title} errors" for m in models]]


def frame_tiles(frame: Frame, preds: Sequence[np.ndarray]) -> list[np.ndarray]:
    """One sheet row's tiles at frame size: inputs, each prediction over RGB, each error map."""
    from luseg.evaluation.predict import overlay

    shown = [resize_labels(p, frame.gt.shape) for p in preds]
    tiles = [frame.rgb, colorize_depth(frame.depth), colorize_labels(frame.gt)]
    tiles += [overlay(frame.rgb, p) for p in shown]
    return tiles + [colorize_errors(error_map(p.astype(np.uint8), frame.gt)) for p in shown]


def render_sheet(
    frames: Sequence[Frame],
    models: Sequence[Model],
    preds: Mapping[str, Sequence[np.ndarray]],
    *,
    rows: int = 4,
    tile_width: int = 256,
) -> np.ndarray:
    """RGB uint8 sheet: a header of column titles, a row per chosen frame, the legend strip."""
    chosen = spread(len(frames), rows)
    height, width = sheet_shape(len(chosen), len(models), frames[0].gt.shape, tile_width)
    tile_h = _tile_height(frames[0].gt.shape, tile_width)
    sheet = np.full((height, width, 3), 255, np.uint8)
    for c, title in enumerate(sheet_titles(models, frames)):
        x = c * (tile_width + SHEET_GAP)
        sheet[:SHEET_HEADER, x : x + tile_width] = STRIP_GREY
        _put_text(sheet, title, (x + 4, SHEET_HEADER - 7), tile_width - 8)
    for r, i in enumerate(chosen):
        f = frames[i]
        y = SHEET_HEADER + r * (tile_h + SHEET_GAP)
        for c, tile in enumerate(frame_tiles(f, [preds[m.key][i] for m in models])):
            x = c * (tile_width + SHEET_GAP)
            sheet[y : y + tile_h, x : x + tile_width] = cv2.resize(
                tile, (tile_width, tile_h), interpolation=cv2.INTER_NEAREST
            )
        if f.name:
            _put_text(sheet, f.name, (4, y + 16), tile_width - 8)
    legend = draw_legend(width)
    sheet[height - len(legend) :] = legend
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
