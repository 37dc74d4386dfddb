"""Writing the LunarSeg layout (DESIGN §3.1, specs/simulator.md §5.5): `<out>/{image,depth,label,meta}/<name>`,
split files, `scenes.csv`, per-scene split files.

Every file is encoded in memory and written to a temporary name in the same folder, then renamed
(`os.replace` is atomic), so an interrupted run leaves whole files or none. PNG compression is fixed so the same
arrays always give the same bytes.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from luseg.errors import LusegError

SUBDIRS = ("image", "depth", "label", "meta")
SPLITS = ("train", "validation", "test")
PNG_LEVEL = 1  # fast; fixed so output bytes are reproducible
TMP_MARK = ".tmp-"


def atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


# Measured on simulator frames (2-core CPU): noisy RGB with Huffman coding alone + the SUB filter encodes 2x
# faster than the defaults for ~10 % more bytes; depth and labels (long runs) are best with RLE + SUB.
_C, _S, _F = cv2.IMWRITE_PNG_COMPRESSION, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_FILTER
PNG_RGB = [_C, PNG_LEVEL, _S, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY, _F, cv2.IMWRITE_PNG_FILTER_SUB]
PNG_GREY = [_C, PNG_LEVEL, _S, cv2.IMWRITE_PNG_STRATEGY_RLE, _F, cv2.IMWRITE_PNG_FILTER_SUB]


def encode_png(img: np.ndarray) -> bytes:
    params = PNG_GREY
    if img.ndim == 3:  # OpenCV writes BGR
        img = np.ascontiguousarray(img[..., ::-1])
        params = PNG_RGB
    ok, buf = cv2.imencode(".png", img, params)
    if not ok:
        raise LusegError("PNG encoding failed")
    return buf.tobytes()


def prepare_out(out: Path, overwrite: bool) -> None:
    """Create the layout folders; refuse a non-empty folder unless `overwrite` (then clear our own files)."""
    if out.exists() and not out.is_dir():
        raise LusegError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise LusegError(f"{out}: folder is not empty (pass --overwrite to replace its dataset)")
        clear_dataset(out)
    for sub in SUBDIRS:
        (out / sub).mkdir(parents=True, exist_ok=True)


def clear_dataset(out: Path) -> None:
    """Remove files of a previous dataset in `out` (our layout only; anything else is left alone)."""
    for sub, ext in (("image", ".png"), ("depth", ".png"), ("label", ".png"), ("meta", ".json")):
        d = out / sub
        if d.is_dir():
            for f in d.iterdir():
                if f.is_file() and (f.suffix == ext or TMP_MARK in f.name):
                    f.unlink()
    for f in out.iterdir():
        if f.is_file() and (
            f.name in ("scenes.csv", "simulate.json", "stats.png")
            or (f.suffix == ".txt" and f.stem.split("_")[0] in SPLITS)
        ):
            f.unlink()


def remove_temporaries(out: Path) -> None:
    """Delete half-written temporary files (after an interrupted run)."""
    for sub in SUBDIRS:
        d = out / sub
        if d.is_dir():
            for f in d.glob(f".*{TMP_MARK}*"):
                f.unlink(missing_ok=True)


def write_frame(
    out: Path, name: str, rgb: np.ndarray, depth_mm: np.ndarray, label: np.ndarray, meta: dict
) -> None:
    atomic_write(out / "image" / f"{name}.png", encode_png(rgb))
    atomic_write(out / "depth" / f"{name}.png", encode_png(depth_mm))
    atomic_write(out / "label" / f"{name}.png", encode_png(label))
    atomic_write(
        out / "meta" / f"{name}.json",
        (json.dumps(meta, sort_keys=True, separators=(",", ":")) + "\n").encode(),
    )


def write_lines(path: Path, lines: Iterable[str]) -> None:
    text = "".join(f"{line}\n" for line in lines)
    atomic_write(path, text.encode())


def write_index(out: Path, splits: dict[str, list[str]], scene_of: dict[str, str]) -> None:
    """Split files, per-scene split files and scenes.csv; written after every frame exists."""
    scenes = sorted(set(scene_of.values()))
    for split in SPLITS:
        names = sorted(splits.get(split, []))
        write_lines(out / f"{split}.txt", names)
        for scene in scenes:
            own = [n for n in names if scene_of[n] == scene]
            if own:
                write_lines(out / f"{split}_{scene}.txt", own)
    rows = ["name,scene"] + [f"{n},{scene_of[n]}" for n in sorted(scene_of)]
    write_lines(out / "scenes.csv", rows)
