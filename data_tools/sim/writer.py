"""Writing the LunarSeg layout: `<out>/{image,depth,label,meta}/<name>`,
split files, `scenes.csv`, per-scene split files.

Every file is encoded in memory and written to a temporary name in the same folder, then renamed
(`os.replace` is atomic), so an interrupted run leaves whole files or none. PNG compression is fixed so the same
arrays always give the same bytes.

Before the first frame, `simulate-manifest.json` lists every file the run is about to write. It is what makes
a folder "a dataset this simulator wrote": `--overwrite` removes exactly the files it lists (and their
temporaries), a non-empty folder without one is refused, and nothing else in the folder is ever removed or
replaced (a planned file that already exists and is not listed stops the run before it starts).

`simulate.json` (`DONE_FILE`, the run's record) is written after every other file: a folder with the manifest
and without it is a run still going or one cut short, never a dataset to train on. Rerunning the same command
into it resumes it: the manifest records the request (a hash of the arguments, presets and simulator code), and
for the same request the frames already whole are kept. Another request, or `--overwrite`, starts it afresh.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np

from luseg.data.files import SIM_DONE, SIM_MANIFEST
from luseg.errors import LusegError

MANIFEST = SIM_MANIFEST
MANIFEST_SCHEMA = "luseg.simulate-manifest/1"
DONE_FILE = SIM_DONE  # the completion marker: written last (data_tools.sim.simulate)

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


def frame_files(names: Iterable[str]) -> list[str]:
    """The files `write_frame` writes for `names`, relative to the dataset root."""
    return [f"{sub}/{n}.{'json' if sub == 'meta' else 'png'}" for n in names for sub in SUBDIRS]


def index_files(splits: dict[str, list[str]], scene_of: dict[str, str]) -> list[str]:
    """The files `write_index` writes: split files, per-scene split files, scenes.csv."""
    scenes = sorted(set(scene_of.values()))
    out = []
    for split in SPLITS:
        out.append(f"{split}.txt")
        names = set(splits.get(split, []))
        out += [f"{split}_{scene}.txt" for scene in scenes if any(scene_of[n] == scene for n in names)]
    return [*out, "scenes.csv"]


def read_manifest(out: Path) -> list[str] | None:
    """The relative paths the manifest in `out` lists (None without one); each must stay inside `out`."""
    path = out / MANIFEST
    if not path.is_file():
        return None
    try:  # (json, not luseg.runs: the frame writers run in worker processes that need no torch)
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise LusegError(f"{path}: unreadable simulator manifest ({err})") from None
    files = data.get("files") if isinstance(data, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise LusegError(f"{path}: not a simulator manifest (expected {{files: [relative paths]}})")
    for rel in files:
        p = Path(rel)
        if not rel or p.is_absolute() or ".." in p.parts or rel == MANIFEST:
            raise LusegError(f"{path}: lists {rel!r}, which is not a file inside the dataset folder")
    return files


def manifest_request(out: Path) -> str | None:
    """The request hash the manifest in `out` records (None: none, or a manifest from before requests)."""
    try:
        data = json.loads((out / MANIFEST).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return data.get("request") if isinstance(data, dict) else None


def write_manifest(out: Path, files: list[str], request: str | None = None) -> None:
    record = {"schema": MANIFEST_SCHEMA, "files": files, "request": request}
    atomic_write(out / MANIFEST, (json.dumps(record, indent=0) + "\n").encode())


def prepare_out(out: Path, overwrite: bool, planned: list[str] = (), request: str | None = None) -> bool:
    """Make `out` ready for a dataset of the `planned` files and write its manifest (module docstring).
    Returns True when it resumes a run of the same `request` that was cut short (its files are kept).

    An empty or new folder is used as it is. A folder holding a complete dataset is replaced with
    `overwrite`, an incomplete one always: the files its manifest lists are removed, nothing else. Any
    other non-empty folder is refused.
    """
    if out.exists() and not out.is_dir():
        raise LusegError(f"{out}: exists and is not a folder")
    old = read_manifest(out) if out.is_dir() else None
    if out.is_dir() and any(out.iterdir()):
        if old is None:
            raise LusegError(
                f"{out}: folder is not empty and holds no dataset written by `luseg simulate` (no {MANIFEST}); "
                "--overwrite replaces only such a dataset: choose an empty or new folder"
            )
        complete = (out / DONE_FILE).is_file()
        if complete and not overwrite:
            raise LusegError(f"{out}: holds a simulated dataset (pass --overwrite to replace it)")
        if (
            not complete
            and not overwrite
            and request
            and manifest_request(out) == request
            and old == list(planned)
        ):
            remove_temporaries(out, old)
            return True
    ours = set(old or ())
    clash = next((rel for rel in planned if rel not in ours and (out / rel).exists()), None)
    if clash is not None:
        raise LusegError(f"{out / clash}: exists and was not written by `luseg simulate`; not replacing it")
    if old is not None:
        clear_dataset(out, old)
    for sub in SUBDIRS:
        (out / sub).mkdir(parents=True, exist_ok=True)
    write_manifest(out, list(planned), request)
    return False


def clear_dataset(out: Path, files: list[str]) -> None:
    """Remove the listed files of a previous dataset in `out`, their temporaries, then the manifest.
    The completion marker goes first, so the folder never looks complete while files are missing."""
    for rel in sorted(files, key=lambda rel: rel != DONE_FILE):
        p = out / rel
        if p.is_file() or p.is_symlink():
            p.unlink()
    remove_temporaries(out, files)
    (out / MANIFEST).unlink(missing_ok=True)


def remove_temporaries(out: Path, files: Iterable[str]) -> None:
    """Delete the half-written temporaries of the listed files (after an interrupted run)."""
    by_folder: dict[Path, set[str]] = {}
    for rel in files:
        p = out / rel
        by_folder.setdefault(p.parent, set()).add(p.name)
    for folder, names in by_folder.items():
        if folder.is_dir():
            for f in folder.glob(f".*{TMP_MARK}*"):
                if f.name[1:].split(TMP_MARK)[0] in names:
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
    """Split files, per-scene split files and scenes.csv (`index_files`); written after every frame exists."""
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
