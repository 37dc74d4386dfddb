"""`luseg data import-npo-samples SRC DST`: the public NPO sample visualisations -> the NPO layout.

SRC holds the lab-sun/InconSeg `samples/` frames (NPO layout: luseg.data.npo):
    left/left<id>.png     RGB photo                       -> DST/left/left<id>.png, copied byte for byte
    label/label<id>.png   colour-coded labels (RGB)       -> DST/labels/label<id>.png, uint8 {0,1,2}
    depth/depth<id>.png   jet-coloured depth (RGB)        -> DST/depth/depth<id>.png, uint16 relative depth
and DST gets test.txt with every id (sorted) and empty train.txt / validation.txt.

Labels: exact palette (RGB) (0,0,0) -> 0 background, (192,64,0) -> 1 negative, (64,0,128) -> 2
positive; any other colour is a DatasetError naming the file, the colour and a pixel.

Depth: the visualisations use a jet-like colour map that, fitted on the fixture colours, is the
piecewise-linear path (RGB) dark blue (0,0,131) -> blue (0,0,255) -> cyan (0,255,255) -> yellow
(255,255,0) -> red (255,0,0) -> dark red (131,0,0), every channel moving at the same rate (4 codes per
map step), so the map position is the cumulative Chebyshev length along the path. Each pixel is
projected onto the nearest point of that path (exact and vectorised over the distinct colours; the
continuous limit of a lookup table). The position t in [0, 1] grows with distance (near = blue,
far = red) and is written as 1 + round(t * 65534) in 1..65535; the "no depth" colour (0,0,131) is
exactly 0. The metric scale is not recoverable, so this is *relative* depth (use depth_mode `max`,
or `metric` with the full-scale convention of luseg.data.depth). A colour farther than
`tolerance` from the map is a DatasetError: the file is not a jet depth visualisation.

Files are written to a temporary name and renamed (atomic), the split files last, so an interrupted
import leaves no torn file and fails `luseg data check` (no test.txt) instead of passing half-done.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from luseg.atomic import atomic_write
from luseg.data.files import read_bytes, read_png, read_rgb
from luseg.errors import DatasetError, LusegError

# RGB colour -> class index (the samples' palette).
LABEL_PALETTE: dict[tuple[int, int, int], int] = {(0, 0, 0): 0, (192, 64, 0): 1, (64, 0, 128): 2}
NO_DEPTH_RGB = (0, 0, 131)
JET_NODES = np.array(
    [(0, 0, 131), (0, 0, 255), (0, 255, 255), (255, 255, 0), (255, 0, 0), (131, 0, 0)], dtype=np.float64
)
DEPTH_MAX_CODE = 65535
DEFAULT_TOLERANCE = 16.0  # RGB distance; the fixture colours lie within 0.71 of the path
_ID = re.compile(r"left(.+)\.png")


# ---- the colour map ----------------------------------------------------------------------------------
def _segments() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment starts [S,3], directions [S,3] and start positions t [S] (t in [0,1])."""
    starts, ends = JET_NODES[:-1], JET_NODES[1:]
    steps = np.abs(ends - starts).max(axis=1)  # Chebyshev length: channels move at one common rate
    t0 = np.concatenate([[0.0], np.cumsum(steps)[:-1]]) / steps.sum()
    return starts, ends - starts, t0


def jet_colour(t: np.ndarray) -> np.ndarray:
    """The forward map: positions t in [0,1] (any shape) -> uint8 RGB colours [..., 3]."""
    starts, dirs, t0 = _segments()
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    lengths = np.diff(np.concatenate([t0, [1.0]]))
    seg = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(t0) - 1)
    u = (t - t0[seg]) / lengths[seg]
    return np.rint(starts[seg] + u[..., None] * dirs[seg]).astype(np.uint8)


def jet_position(colours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RGB colours [N,3] -> (position t in [0,1] of the nearest point on the map, distance to it)."""
    starts, dirs, t0 = _segments()
    lengths = np.diff(np.concatenate([t0, [1.0]]))
    c = colours.astype(np.float64)[:, None, :]  # [N,1,3] against [S,3]
    u = np.clip(((c - starts) * dirs).sum(-1) / (dirs * dirs).sum(-1), 0.0, 1.0)  # [N,S]
    dist = np.linalg.norm(c - (starts + u[..., None] * dirs), axis=-1)
    best = dist.argmin(axis=1)
    rows = np.arange(len(colours))
    return t0[best] + u[rows, best] * lengths[best], dist[rows, best]


def _packed(rgb: np.ndarray) -> np.ndarray:
    r, g, b = (rgb[..., i].astype(np.int32) for i in range(3))
    return (r << 16) | (g << 8) | b


def _where(mask: np.ndarray) -> str:
    y, x = np.argwhere(mask)[0]
    return f"x={x}, y={y}"


# ---- decoders ----------------------------------------------------------------------------------------
def decode_label(rgb: np.ndarray, path: Path) -> np.ndarray:
    """Colour label visualisation [H,W,3] (RGB order) -> uint8 class indices [H,W]."""
    codes = _packed(rgb)
    label = np.zeros(codes.shape, np.uint8)
    known = np.zeros(codes.shape, bool)
    for colour, index in LABEL_PALETTE.items():
        hit = codes == _packed(np.array(colour))
        label[hit] = index
        known |= hit
    if not known.all():
        y, x = np.argwhere(~known)[0]
        colour = tuple(int(v) for v in rgb[y, x])
        raise DatasetError(
            f"{path}: unknown label colour RGB {colour} at pixel x={x}, y={y} ({int((~known).sum())} pixels "
            f"outside the palette {', '.join(map(str, LABEL_PALETTE))})"
        )
    return label


def decode_depth(rgb: np.ndarray, path: Path, tolerance: float = DEFAULT_TOLERANCE) -> np.ndarray:
    """Jet depth visualisation [H,W,3] (RGB order) -> uint16 relative depth [H,W] (0 = no depth)."""
    codes = _packed(rgb)
    distinct, inverse = np.unique(codes.ravel(), return_inverse=True)
    colours = np.stack([(distinct >> 16) & 255, (distinct >> 8) & 255, distinct & 255], axis=1)
    t, dist = jet_position(colours)
    off = dist > tolerance
    if off.any():
        colour = tuple(int(v) for v in colours[np.argmax(off)])
        where = _where(codes == distinct[np.argmax(off)])
        raise DatasetError(
            f"{path}: colour RGB {colour} at pixel {where} is not on the jet depth colour map "
            f"(distance {dist[off].max():.1f} > {tolerance:g})"
        )
    values = (1 + np.rint(t * (DEPTH_MAX_CODE - 1))).astype(np.uint16)
    values[distinct == _packed(np.array(NO_DEPTH_RGB))] = 0
    return values[inverse].reshape(codes.shape)


def read_visualisation(path: Path) -> np.ndarray:
    """A 3-channel colour visualisation PNG as RGB [H,W,3] uint8."""
    image, _ = read_png(path)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        n = 1 if image.ndim == 2 else image.shape[2]
        raise DatasetError(f"{path}: {n}-channel {image.dtype} image, expected an 8-bit RGB visualisation")
    return np.ascontiguousarray(image[:, :, ::-1])


# ---- the import --------------------------------------------------------------------------------------
@dataclass
class ImportSummary:
    ids: list[str]
    class_pixels: np.ndarray  # [3] background, negative, positive
    depth_valid: int
    pixels: int

    def line(self, dst: Path) -> str:
        bg, neg, pos = (int(v) for v in self.class_pixels)
        return (
            f"imported {len(self.ids)} NPO sample frames into {dst} (test {len(self.ids)}, train 0, "
            f"validation 0); label pixels background {bg}, negative {neg}, positive {pos}; "
            f"depth valid {100 * self.depth_valid / max(self.pixels, 1):.1f} %"
        )


def find_ids(src: Path) -> list[str]:
    """Ids of SRC/left/left<id>.png, sorted; every id needs its depth and label, and vice versa."""
    left = src / "left"
    if not left.is_dir():
        raise DatasetError(f"{left}: missing folder (expected left/left<id>.png)")
    ids = sorted(m.group(1) for p in left.iterdir() if (m := _ID.fullmatch(p.name)))
    if not ids:
        raise DatasetError(f"{left}: no left<id>.png files")
    for folder, prefix in (("depth", "depth"), ("label", "label")):
        for i in ids:
            path = src / folder / f"{prefix}{i}.png"
            if not path.is_file():
                raise DatasetError(f"{path}: missing file")
        for path in sorted((src / folder).glob(f"{prefix}*.png")):
            if path.name[len(prefix) : -4] not in ids:
                raise DatasetError(f"{path}: no matching left/left<id>.png")
    return ids


def import_npo_samples(
    src: str | Path, dst: str | Path, overwrite: bool = False, tolerance: float = DEFAULT_TOLERANCE
) -> ImportSummary:
    """Convert the visualisations in `src` to the NPO layout in `dst` (see the module docstring)."""
    src, dst = Path(src), Path(dst)
    if not src.is_dir():
        raise DatasetError(f"{src}: missing source folder")
    if dst.exists() and not dst.is_dir():
        raise LusegError(f"{dst}: exists and is not a folder")
    if dst.is_dir() and any(dst.iterdir()) and not overwrite:
        raise LusegError(f"{dst}: not empty (pass --overwrite to write into it)")
    ids = find_ids(src)
    for folder in ("left", "depth", "labels"):
        (dst / folder).mkdir(parents=True, exist_ok=True)
    summary = ImportSummary(ids=ids, class_pixels=np.zeros(3, np.int64), depth_valid=0, pixels=0)
    bar = tqdm(ids, desc="import", unit="frame", file=sys.stderr, disable=None if len(ids) >= 50 else True)
    for i in bar:
        label, depth = _import_frame(src, dst, i, tolerance)
        summary.class_pixels += np.bincount(label.ravel(), minlength=3)[:3]
        summary.depth_valid += int(np.count_nonzero(depth))
        summary.pixels += depth.size
    atomic_write(dst / "train.txt", b"")
    atomic_write(dst / "validation.txt", b"")
    atomic_write(dst / "test.txt", "".join(f"{i}\n" for i in ids).encode())
    return summary


def _import_frame(src: Path, dst: Path, i: str, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    left_path = src / "left" / f"left{i}.png"
    rgb = read_rgb(left_path)  # validates the photo (3 channels, intact PNG) before it is copied
    label_path, depth_path = src / "label" / f"label{i}.png", src / "depth" / f"depth{i}.png"
    label = decode_label(read_visualisation(label_path), label_path)
    depth = decode_depth(read_visualisation(depth_path), depth_path, tolerance)
    for path, image in ((label_path, label), (depth_path, depth)):
        if image.shape != rgb.shape[:2]:
            raise DatasetError(
                f"{path}: size {image.shape[1]}x{image.shape[0]} does not match {left_path} "
                f"({rgb.shape[1]}x{rgb.shape[0]}) (W x H)"
            )
    atomic_write(dst / "left" / f"left{i}.png", read_bytes(left_path))
    atomic_write(dst / "labels" / f"label{i}.png", _png(label))
    atomic_write(dst / "depth" / f"depth{i}.png", _png(depth))
    return label, depth


def _png(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise LusegError("PNG encoding failed")
    return buf.tobytes()


# ---- CLI ---------------------------------------------------------------------------------------------
def _run(args: argparse.Namespace) -> int:
    summary = import_npo_samples(args.src, args.dst, overwrite=args.overwrite, tolerance=args.tolerance)
    print(summary.line(Path(args.dst)))
    return 0


def register(commands) -> None:
    parser = commands.add(
        "data import-npo-samples",
        _run,
        help="convert NPO sample visualisations (left/, depth/, label/) into the NPO dataset layout",
    )
    parser.add_argument("src", help="folder with left/left<id>.png, depth/depth<id>.png, label/label<id>.png")
    parser.add_argument("dst", help="output folder (NPO layout); must be empty unless --overwrite")
    parser.add_argument("--overwrite", action="store_true", help="write into a non-empty DST")
    parser.add_argument(
        "--tolerance",
        type=float,
        default=DEFAULT_TOLERANCE,
        help=f"largest RGB distance of a depth colour from the jet map (default {DEFAULT_TOLERANCE:g})",
    )
