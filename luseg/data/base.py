"""The shared RGB-D segmentation reader behind `LunarSeg` and `NPO`.

A layout subclass says where a sample's files are (`files_for`), which scene each sample belongs to
(`scene_tags`) and how its depth codes scale to metres (`depth_codes_m`). Everything else (split
reading, validation, and through `luseg.data.sample.item_from_arrays` resizing, depth normalisation,
augmentation and the item dict) is shared, so both datasets behave identically. Per item: read +
validate -> `item_from_arrays` (resize -> depth normalisation -> augmentation -> tensors).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from torch.utils.data import Dataset

from luseg.data import depth as depth_codes
from luseg.data.files import check_same_size, read_depth, read_label, read_names, read_rgb, split_path
from luseg.data.sample import ItemRecipe, RawSample, SampleFiles, item_from_arrays
from luseg.data.transforms import Augment, Size, augment_rng
from luseg.errors import LusegError


class RGBDDataset(Dataset):
    """Reads `<root>/<split>.txt` and serves item dicts; see the subclasses for the layouts.

    Args:
        root: dataset folder.
        split: split file stem (`train`, `validation`, `test`, or any other `<split>.txt`).
        size: (H, W) network input size, or None for the stored size.
        depth_mode: `max` (per-image maximum, guarded) or `metric` (metres / max_range_m, clipped).
        max_range_m: range mapped to 1.0 in `metric` mode.
        near_m: distance mapped to 1.0 in `inverse` mode (d = min(1, near_m / z), no depth = 0).
        augment: None (off) or an augmentation dict (see `luseg.data.transforms`).
        limit: keep only the first `limit` names of the split (deterministic subset).
        seed: seeds the augmentation streams (with the epoch and the index).
        depth_scale_m: metres per depth code, overriding the layout's default (None = layout default).
    """

    dataset_name: ClassVar[str] = ""
    # Metres per depth code by stored dtype, where the layout documents its encoding (else unknown).
    depth_codes_m: ClassVar[Mapping[np.dtype, float]] = {}

    def __init__(
        self,
        root: str | Path,
        split: str = "train",
        size: Sequence[int] | None = None,
        depth_mode: str = depth_codes.DEFAULT_DEPTH_MODE,
        max_range_m: float = depth_codes.DEFAULT_MAX_RANGE_M,
        augment: Mapping[str, Any] | None = None,
        limit: int | None = None,
        seed: int = 0,
        depth_scale_m: float | None = None,
        near_m: float = depth_codes.DEFAULT_NEAR_M,
        cache: bool = False,
    ) -> None:
        self.root = Path(root)
        # cache: keep each sample's stored arrays (uint8 / uint16, as decoded) in memory after the first
        # read, so later epochs skip PNG decoding; the item is computed from them exactly as without it.
        self._cache: dict[int, RawSample] | None = {} if cache else None
        self.split = split
        self.recipe = self.item_recipe(size, depth_mode, max_range_m, near_m, depth_scale_m, augment)
        self.seed = int(seed)
        self.epoch = 0
        if limit is not None and (not isinstance(limit, int) or limit < 0):
            raise LusegError(f"data.limit: expected a non-negative integer or null, got {limit!r}")
        names = read_names(split_path(self.root, split), self.root)
        tags = self.scene_tags(names)
        if limit is not None:
            names, tags = names[:limit], tags[:limit]
        self.names: list[str] = names
        self.scenes: list[str] = tags  # one tag per sample, so evaluation needs no image I/O
        self.files: list[SampleFiles] = [self.files_for(n) for n in names]

    @classmethod
    def item_recipe(
        cls,
        size: Sequence[int] | None = None,
        depth_mode: str = depth_codes.DEFAULT_DEPTH_MODE,
        max_range_m: float = depth_codes.DEFAULT_MAX_RANGE_M,
        near_m: float = depth_codes.DEFAULT_NEAR_M,
        depth_scale_m: float | None = None,
        augment: Mapping[str, Any] | None = None,
    ) -> ItemRecipe:
        """How this layout's frames become items with these settings (the arguments of `__init__`)."""
        checked = _check_size(size)
        depth_codes.check_mode(depth_mode, max_range_m)
        return ItemRecipe(
            cls.dataset_name, checked, depth_mode, float(max_range_m), float(near_m), depth_scale_m,
            cls.depth_codes_m, Augment.from_config(augment),
        )  # fmt: skip

    # The recipe's settings, read-only: a dataset's items never change after it is built.
    size = property(lambda self: self.recipe.size)
    depth_mode = property(lambda self: self.recipe.depth_mode)
    max_range_m = property(lambda self: self.recipe.max_range_m)
    near_m = property(lambda self: self.recipe.near_m)
    augment = property(lambda self: self.recipe.augment)

    # ---- layout hooks --------------------------------------------------------------------------------
    def files_for(self, name: str) -> SampleFiles:
        raise NotImplementedError

    def scene_tags(self, names: list[str]) -> list[str]:
        return [""] * len(names)

    # ---- reading -------------------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.names)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation streams of `epoch` (call before iterating; workers copy it)."""
        self.epoch = int(epoch)

    def read(self, index: int) -> RawSample:
        """The stored arrays of sample `index`, validated (DatasetError on any fault)."""
        files = self.files[index]
        rgb = read_rgb(files.rgb)
        depth = read_depth(files.depth)
        label = read_label(files.label)
        check_same_size(files.rgb, rgb.shape, {files.depth: depth, files.label: label})
        return RawSample(rgb=rgb, depth=depth, label=label)

    def depth_scale_m(self, dtype: np.dtype) -> float | None:
        """Metres per depth code for this dtype, or None where the scale is unknown."""
        return self.recipe.scale_m(dtype)

    def depth_metres(self, index: int) -> np.ndarray | None:
        """Stored depth of sample `index` in metres (float32, 0 = none) if the scale is known, else None."""
        raw = read_depth(self.files[index].depth)
        return depth_codes.to_metres(raw, self.depth_scale_m(raw.dtype))

    def _stored(self, index: int) -> RawSample:
        if self._cache is None:
            return self.read(index)
        if index not in self._cache:
            self._cache[index] = self.read(index)
        return self._cache[index]

    def __getitem__(self, index: int) -> dict[str, Any]:
        # The stream is made only when it is used: an unaugmented item draws nothing.
        rng = augment_rng(self.seed, self.epoch, index) if self.augment is not None else None
        return item_from_arrays(
            self._stored(index), self.recipe, name=self.names[index], scene=self.scenes[index], rng=rng
        )

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(root={str(self.root)!r}, split={self.split!r}, n={len(self)}, "
            f"size={self.size}, depth_mode={self.depth_mode!r}, augment={self.augment})"
        )


def _check_size(size: Sequence[int] | None) -> Size | None:
    if size is None:
        return None
    try:
        h, w = (int(v) for v in size)
    except (TypeError, ValueError):
        raise LusegError(f"data.size: expected [H, W] or null, got {size!r}") from None
    if h <= 0 or w <= 0:
        raise LusegError(f"data.size: expected positive [H, W], got {size!r}")
    return (h, w)
