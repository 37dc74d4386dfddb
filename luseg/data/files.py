"""Reading and validating the files of a dataset: PNG images and split files.

Every reader raises `DatasetError("<path>: <fault>")` on bad input and never repairs anything. The same
functions serve training-time loading and `luseg data check`, so both see exactly the same faults.

PNGs are checked structurally before decoding (signature, every chunk's length and CRC, a final IEND
chunk, an image-data stream that inflates completely) because OpenCV decodes a truncated or corrupt
file partially or returns None, and libpng prints its complaint to stderr instead of raising. Images
are decoded with `cv2.IMREAD_UNCHANGED` so channel counts and bit depths are
seen as stored (an RGBA image is 4 channels, a 16-bit depth stays 16-bit).
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from luseg import IGNORE_INDEX, NUM_CLASSES
from luseg.errors import DatasetError

# A simulated dataset folder: `luseg simulate` writes the list of its files first and its record (the
# completion marker) last, so a folder with the list but no record is being written or was cut short.
SIM_MANIFEST = "simulate-manifest.json"
SIM_DONE = "simulate.json"


def simulation_incomplete(root: str | Path) -> bool:
    """True for a folder a simulation is still writing or never finished (nothing may train on it)."""
    root = Path(root)
    return (root / SIM_MANIFEST).is_file() and not (root / SIM_DONE).is_file()


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# PNG colour types (IHDR byte 9), for readable messages.
_COLOUR_TYPES = {0: "grayscale", 2: "RGB", 3: "palette", 4: "grayscale+alpha", 6: "RGBA"}
_SAMPLES_PER_PIXEL = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
LABEL_VALUES = (*range(NUM_CLASSES), IGNORE_INDEX)
_LABEL_SET = "{" + ",".join(str(v) for v in LABEL_VALUES) + "}"


@dataclass(frozen=True)
class PngHeader:
    """The IHDR fields of a PNG."""

    width: int
    height: int
    bit_depth: int
    colour_type: int
    interlaced: bool

    @property
    def kind(self) -> str:
        return _COLOUR_TYPES.get(self.colour_type, f"colour type {self.colour_type}")


def read_bytes(path: Path, what: str = "file", allow_empty: bool = False) -> bytes:
    """The whole file, or DatasetError for a missing / unreadable / (unless allowed) empty one."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing {what}") from None
    except IsADirectoryError:
        raise DatasetError(f"{path}: is a directory, expected a file") from None
    except OSError as err:
        raise DatasetError(f"{path}: unreadable ({err.strerror or err})") from None
    if not data and not allow_empty:
        raise DatasetError(f"{path}: empty {what}")
    return data


def png_header(path: Path, data: bytes) -> PngHeader:
    """Check a PNG's structure and return its IHDR fields.

    Signature, every chunk's length and CRC, a closing IEND, and an image-data stream that inflates
    completely to at least the rows the header promises.
    """
    if not data.startswith(PNG_SIGNATURE):
        raise DatasetError(f"{path}: not a PNG file (bad signature)")
    view = memoryview(data)
    pos, header, idat = len(PNG_SIGNATURE), None, []
    while True:
        if pos + 12 > len(data):
            raise DatasetError(f"{path}: truncated PNG (no IEND chunk)")
        length = int.from_bytes(view[pos : pos + 4], "big")
        ctype = bytes(view[pos + 4 : pos + 8])
        end = pos + 12 + length
        if end > len(data):
            raise DatasetError(f"{path}: truncated PNG ({ctype.decode('latin-1')} chunk cut short)")
        crc = int.from_bytes(view[end - 4 : end], "big")
        if zlib.crc32(view[pos + 4 : end - 4]) != crc:
            raise DatasetError(f"{path}: corrupt PNG (CRC mismatch in {ctype.decode('latin-1')} chunk)")
        if ctype == b"IHDR" and length >= 13:
            body = view[pos + 8 : pos + 21]
            header = PngHeader(
                width=int.from_bytes(body[0:4], "big"),
                height=int.from_bytes(body[4:8], "big"),
                bit_depth=body[8],
                colour_type=body[9],
                interlaced=bool(body[12]),
            )
        if ctype == b"IDAT":
            idat.append(view[pos + 8 : end - 4])
        if ctype == b"IEND":
            break
        pos = end
    if header is None:
        raise DatasetError(f"{path}: corrupt PNG (no IHDR chunk)")
    _check_image_data(path, header, b"".join(idat))
    return header


def _check_image_data(path: Path, header: PngHeader, stream: bytes) -> None:
    """Inflate the IDAT stream: libpng would print a warning and OpenCV return None on a bad one."""
    inflater = zlib.decompressobj()
    try:
        raw = inflater.decompress(stream)
    except zlib.error as err:
        raise DatasetError(f"{path}: corrupt PNG (image data: {err})") from None
    if not inflater.eof:
        raise DatasetError(f"{path}: truncated PNG (image data stream ends early)")
    samples = _SAMPLES_PER_PIXEL.get(header.colour_type, 0)
    row_bytes = 1 + (header.width * samples * header.bit_depth + 7) // 8  # 1 filter byte per row
    if not header.interlaced and samples and len(raw) < header.height * row_bytes:
        raise DatasetError(f"{path}: truncated PNG (image data holds fewer rows than the header says)")


def read_png(path: Path) -> tuple[np.ndarray, PngHeader]:
    """Decode a structurally valid PNG as stored (IMREAD_UNCHANGED)."""
    data = read_bytes(path)
    header = png_header(path, data)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.shape[:2] != (header.height, header.width):
        raise DatasetError(f"{path}: unreadable PNG (OpenCV could not decode it)")
    if header.bit_depth < 8:
        # libpng rescales 1/2/4-bit samples to 0..255, which would silently change index values.
        raise DatasetError(f"{path}: {header.bit_depth}-bit PNG, expected 8- or 16-bit samples")
    return image, header


def channels(image: np.ndarray) -> int:
    return 1 if image.ndim == 2 else image.shape[2]


def read_rgb(path: Path) -> np.ndarray:
    """An RGB image, [H,W,3] in RGB order, uint8 or uint16 as stored."""
    image, header = read_png(path)
    n = channels(image)
    if n != 3:
        raise DatasetError(f"{path}: RGB image has {n} channels ({header.kind} PNG), expected 3")
    return np.ascontiguousarray(image[:, :, ::-1])  # OpenCV decodes to BGR


def read_depth(path: Path) -> np.ndarray:
    """A depth map, [H,W] uint8 or uint16 as stored."""
    image, header = read_png(path)
    n = channels(image)
    if n != 1:
        raise DatasetError(f"{path}: depth has {n} channels ({header.kind} PNG), expected single-channel")
    return image


def read_label(path: Path) -> np.ndarray:
    """A class-index map, [H,W] uint8, values in {0,1,2,255}."""
    image, header = read_png(path)
    n = channels(image)
    if n != 1:
        hint = " (palette PNGs decode to colours; store class indices as 8-bit grayscale)"
        raise DatasetError(
            f"{path}: label has {n} channels ({header.kind} PNG), expected single-channel"
            + (hint if header.colour_type == 3 else "")
        )
    check_label_values(path, image)
    return image.astype(np.uint8, copy=False)


def check_label_values(path: Path, label: np.ndarray) -> None:
    counts = np.bincount(label.ravel(), minlength=256)
    present = np.flatnonzero(counts)
    bad = [int(v) for v in present if v not in LABEL_VALUES]
    if bad:
        y, x = np.argwhere(label == bad[0])[0]
        raise DatasetError(
            f"{path}: label value {bad[0]} outside {_LABEL_SET} ({int(counts[bad[0]])} pixels, first at "
            f"x={x}, y={y})" + (f"; other bad values {bad[1:6]}" if len(bad) > 1 else "")
        )


def check_same_size(reference: Path, ref_shape: tuple[int, ...], others: dict[Path, np.ndarray]) -> None:
    """Every image in `others` must have the reference image's height and width."""
    h, w = ref_shape[:2]
    for path, image in others.items():
        if image.shape[:2] != (h, w):
            ih, iw = image.shape[:2]
            raise DatasetError(f"{path}: size {iw}x{ih} does not match {reference} ({w}x{h}) (W x H)")


# ---- split files -----------------------------------------------------------------------------------

_SPLIT_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
_DRIVE = re.compile(r"^[A-Za-z]:")


def split_path(root: Path, split: str) -> Path:
    """`<root>/<split>.txt`; the split name itself must be a plain file stem."""
    if not _SPLIT_NAME.fullmatch(split):
        raise DatasetError(f"{root}: invalid split name {split!r} (letters, digits, '_', '-', '.' only)")
    return Path(root) / f"{split}.txt"


def check_entry(root: Path, name: str, where: str) -> None:
    """A split-file name must stay inside the dataset root (no absolute path, no '..')."""
    if "\x00" in name:
        raise DatasetError(f"{where}: name {name!r} contains a NUL character")
    if name.startswith(("/", "\\")) or _DRIVE.match(name):
        raise DatasetError(f"{where}: name {name!r} is an absolute path (escapes the dataset root)")
    parts = re.split(r"[\\/]", name)
    if ".." in parts:
        raise DatasetError(f"{where}: name {name!r} contains '..' (escapes the dataset root)")
    # Lexical containment as a last guard (symlinked folders inside the root stay allowed).
    base = Path(root).absolute()
    target = Path(root, *parts).absolute()
    if base != target and base not in target.parents:
        raise DatasetError(f"{where}: name {name!r} escapes the dataset root")


def read_names(path: Path, root: Path) -> list[str]:
    """The names in a split file, one per line, whitespace-stripped; blank lines are skipped.

    Each name is checked with `check_entry`; a repeated name is a fault (it would silently weight a
    sample twice).
    """
    try:
        text = read_bytes(path, "split file", allow_empty=True).decode("utf-8")
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not UTF-8 text") from None
    names: list[str] = []
    first_line: dict[str, int] = {}
    for lineno, line in enumerate(text.splitlines(), start=1):
        name = line.strip()
        if not name:
            continue
        where = f"{path}: line {lineno}"
        check_entry(root, name, where)
        if name in first_line:
            raise DatasetError(f"{where}: duplicate name {name!r} (first on line {first_line[name]})")
        first_line[name] = lineno
        names.append(name)
    return names
