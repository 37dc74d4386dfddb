"""`luseg data preview ROOT --out sheet.png`: a contact sheet of a LunarSeg-layout dataset.

One row per frame, a few frames per scene family: RGB | colourised planar depth (log scale, sky black) | RGB
with the label overlaid in the paper's palette (luseg.CLASS_COLORS), the family written beside each group.
Splits, scene tags and PNGs are read by the training reader (`luseg.data.LunarSeg`), with its checks.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from luseg import CLASS_COLORS
from luseg.data.lunarseg import LunarSeg, splits_of
from luseg.errors import DatasetError, LusegError

TILE_W = 320


def frames_by_scene(root: Path) -> dict[str, list[tuple[str, LunarSeg, int]]]:
    """scene -> [(name, reader, index)] over every split of the dataset (`luseg.data`), names sorted."""
    groups: dict[str, list[tuple[str, LunarSeg, int]]] = {}
    for ds in splits_of(root).values():
        for i, (name, scene) in enumerate(zip(ds.names, ds.scenes)):
            groups.setdefault(scene, []).append((name, ds, i))
    return {scene: sorted(items, key=lambda item: item[0]) for scene, items in groups.items()}


def read_frame(ds: LunarSeg, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RGB uint8, depth (as stored), label uint8 of one sample, validated by the dataset reader."""
    raw = ds.read(index)
    rgb = (raw.rgb >> 8).astype(np.uint8) if raw.rgb.dtype == np.uint16 else raw.rgb
    return rgb, raw.depth, raw.label


def colour_depth(depth: np.ndarray) -> np.ndarray:
    """Log-scaled depth (near warm, far cool) from 16-bit mm or 8-bit maps; 0 (no surface) stays black."""
    d = depth.astype(np.float32)
    if depth.dtype == np.uint16:
        d /= 1000.0  # millimetres -> metres
        lo, hi = np.log(1.5), np.log(80.0)
    else:
        lo, hi = np.log(1.0), np.log(255.0)
    valid = d > 0
    t = np.zeros_like(d)
    t[valid] = (np.log(np.maximum(d[valid], 1e-3)) - lo) / (hi - lo)
    u8 = (255 * (1.0 - np.clip(t, 0, 1))).astype(np.uint8)
    col = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)[..., ::-1].copy()
    col[~valid] = 0
    return col


def overlay(rgb: np.ndarray, label: np.ndarray, alpha: float = 0.55) -> np.ndarray:
    pal = np.array(CLASS_COLORS + ((255, 255, 255),) * (256 - len(CLASS_COLORS)), np.float32)
    out = rgb.astype(np.float32)
    mask = (label > 0) & (label != 255)
    out[mask] = (1 - alpha) * out[mask] + alpha * pal[label[mask]]
    return out.astype(np.uint8)


def _text(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.45) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def pick(items: list, k: int) -> list:
    """k items spread evenly over the list (deterministic)."""
    if len(items) <= k:
        return list(items)
    idx = np.linspace(0, len(items) - 1, k).round().astype(int)
    return [items[i] for i in idx]


def contact_sheet(root: Path, per_scene: int = 3, scenes: list[str] | None = None) -> np.ndarray:
    groups = frames_by_scene(root)
    order = sorted(groups) if scenes is None else [s for s in scenes if s in groups]
    if not order:
        raise LusegError(f"{root}: none of the requested scenes are present")
    rows = []
    label_w = 70
    for scene in order:
        for i, (name, ds, index) in enumerate(pick(groups[scene], per_scene)):
            rgb, depth, label = read_frame(ds, index)
            h = round(rgb.shape[0] * TILE_W / rgb.shape[1])
            tiles = [
                cv2.resize(rgb, (TILE_W, h), interpolation=cv2.INTER_AREA),
                cv2.resize(colour_depth(depth), (TILE_W, h), interpolation=cv2.INTER_NEAREST),
                cv2.resize(overlay(rgb, label), (TILE_W, h), interpolation=cv2.INTER_AREA),
            ]
            _text(tiles[0], name, (6, 16), 0.4)
            frac = np.bincount(label.reshape(-1), minlength=3)[:3] / label.size
            _text(tiles[2], f"neg {100 * frac[1]:.1f}%  pos {100 * frac[2]:.1f}%", (6, 16), 0.4)
            side = np.full((h, label_w, 3), 40, np.uint8)
            if i == 0:
                _text(side, scene or "-", (8, h // 2 + 8), 0.9)
            sep = np.full((h, 4, 3), 255, np.uint8)
            rows.append(np.concatenate([side, tiles[0], sep, tiles[1], sep, tiles[2]], 1))
        rows.append(np.full((6, rows[-1].shape[1], 3), 255, np.uint8))
    head = np.full((26, rows[0].shape[1], 3), 40, np.uint8)
    for x, title in ((label_w + 6, "RGB"), (label_w + TILE_W + 10, "depth (log, sky = 0)"),
                     (label_w + 2 * TILE_W + 14, "label: negative / positive")):  # fmt: skip
        _text(head, title, (x, 18), 0.5)
    return np.concatenate([head, *rows[:-1]], 0)


def _handler(args: argparse.Namespace) -> int:
    root = Path(args.root)
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    scenes = [s.strip() for s in args.scenes.split(",")] if args.scenes else None
    sheet = contact_sheet(root, args.per_scene, scenes)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", sheet[..., ::-1])
    if not ok:
        raise LusegError(f"{out}: PNG encoding failed")
    out.write_bytes(buf.tobytes())
    print(f"wrote {out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


def register(commands) -> None:
    p = commands.add(
        "data preview", _handler, "contact sheet of a dataset: RGB | depth | label overlay per scene"
    )
    p.add_argument("root", help="dataset root (LunarSeg layout)")
    p.add_argument("--out", required=True, help="output PNG")
    p.add_argument("--per-scene", type=int, default=3, help="frames per scene family (default 3)")
    p.add_argument("--scenes", default=None, help="only these scene families, comma-separated")
