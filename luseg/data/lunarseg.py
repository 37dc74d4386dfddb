"""The LunarSeg layout, as the LuSeg code and the simulator write it.

    <root>/{train,validation,test}.txt      one sample name per line
    <root>/image/<name>.png                 RGB, 3 channels
    <root>/depth/<name>.png                 single channel; uint16 = millimetres (the simulator's encoding)
    <root>/label/<name>.png                 single channel, {0,1,2,255}

Scene tags (HF/HR/LF/LR) are not recoverable from names. They come from, in order:
  1. `<root>/scenes.csv` with rows `name,scene` (an optional `name,scene` header); every sample of the
     split must have a row;
  2. a split that is itself a per-scene list, `<base>_<SCENE>.txt` (e.g. `test_HF`): every sample is SCENE;
  3. per-scene split files `<root>/<split>_<SCENE>.txt`: their names must belong to the split, and a
     sample may be in at most one of them; samples in none get "";
  4. otherwise "".
"""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import ClassVar

import numpy as np

from luseg.data.base import RGBDDataset
from luseg.data.files import check_entry, read_names, split_path
from luseg.data.sample import SampleFiles
from luseg.errors import DatasetError

SCENES = ("HF", "HR", "LF", "LR")
SCENES_CSV = "scenes.csv"
SPLITS = ("train", "validation", "test")  # the layout's split files, in this order


class LunarSeg(RGBDDataset):
    """LunarSeg reader; arguments as `RGBDDataset`."""

    dataset_name = "lunarseg"
    # 16-bit depth is millimetres (the simulator's encoding); 8-bit depth has no known scale.
    depth_codes_m: ClassVar[Mapping[np.dtype, float]] = {np.dtype(np.uint16): 0.001}

    def files_for(self, name: str) -> SampleFiles:
        return SampleFiles(
            name=name,
            rgb=self.root / "image" / f"{name}.png",
            depth=self.root / "depth" / f"{name}.png",
            label=self.root / "label" / f"{name}.png",
        )

    def scene_tags(self, names: list[str]) -> list[str]:
        return scene_tags(self.root, self.split, names)


def splits_of(root: str | Path, splits: Sequence[str] = SPLITS) -> dict[str, LunarSeg]:
    """A reader (stored size, no augmentation) for each of `splits` whose split file exists in `root`, in
    that order: how tools that look at a whole dataset (statistics, contact sheets) read it."""
    present = {s: LunarSeg(root, s) for s in splits if split_path(Path(root), s).is_file()}
    if not present:
        raise DatasetError(f"{root}: no split file ({', '.join(f'{s}.txt' for s in splits)}) found")
    return present


def scene_tags(root: Path, split: str, names: list[str]) -> list[str]:
    """One scene tag per name, by the rules in the module docstring."""
    csv_path = root / SCENES_CSV
    if csv_path.is_file():
        table = read_scene_csv(csv_path, root)
        missing = [n for n in names if n not in table]
        if missing:
            raise DatasetError(
                f"{csv_path}: no row for sample {missing[0]!r} of {split}.txt ({len(missing)} missing)"
            )
        return [table[n] for n in names]
    base, _, tag = split.rpartition("_")
    if base and tag in SCENES:
        return [tag] * len(names)
    tags = dict.fromkeys(names, "")
    for scene in SCENES:
        path = root / f"{split}_{scene}.txt"
        if not path.is_file():
            continue
        for name in read_names(path, root):
            if name not in tags:
                raise DatasetError(f"{path}: name {name!r} is not in {split}.txt")
            if tags[name]:
                raise DatasetError(f"{path}: name {name!r} is also in {split}_{tags[name]}.txt")
            tags[name] = scene
    return [tags[n] for n in names]


def read_scene_csv(path: Path, root: Path) -> dict[str, str]:
    """`name,scene` rows -> {name: scene}; scene is one of HF/HR/LF/LR or empty."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not UTF-8 text") from None
    except OSError as err:
        raise DatasetError(f"{path}: unreadable ({err.strerror or err})") from None
    table: dict[str, str] = {}
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        cells = [c.strip() for c in row]
        if not any(cells):
            continue
        where = f"{path}: line {lineno}"
        if lineno == 1 and [c.lower() for c in cells] == ["name", "scene"]:
            continue
        if len(cells) != 2 or not cells[0]:
            raise DatasetError(f"{where}: expected 'name,scene', got {','.join(row)!r}")
        name, scene = cells
        check_entry(root, name, where)
        if scene not in SCENES and scene != "":
            raise DatasetError(f"{where}: unknown scene {scene!r} (expected one of {', '.join(SCENES)})")
        if table.get(name, scene) != scene:
            raise DatasetError(f"{where}: sample {name!r} has two scenes ({table[name]}, {scene})")
        table[name] = scene
    return table
