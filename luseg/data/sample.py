"""The dataset item schema shared by every reader, model and evaluator, and the one way to build an item.

An item is a dict:
  rgb     float32 [3,H,W] in [0,1]  (RGB order, divided by the dtype's maximum only, no ImageNet mean/std)
  depth   float32 [1,H,W]           (normalised as configured, see `luseg.data.depth`)
  label   int64   [H,W]             (0 background, 1 negative, 2 positive, 255 ignore)
  name    str, scene str (HF/HR/LF/LR or ""), dataset str ("lunarseg" / "npo")
A batch has the same keys, tensors stacked, the strings as lists (`luseg.data.loader.collate`).

`item_from_arrays` turns the stored arrays of one frame into an item by an `ItemRecipe` (the reader
settings of the data config for one layout). The datasets and `luseg predict` both go through it, so a
frame given to a trained run is prepared byte for byte as its dataset prepared the training frames.
Order: resize to `size` -> depth normalisation -> augmentation (training only) -> tensors.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from luseg.data.depth import DEFAULT_DEPTH_MODE, DEFAULT_MAX_RANGE_M, DEFAULT_NEAR_M, normalise
from luseg.data.transforms import Augment, Size, resize_nearest, resize_rgb

TENSOR_KEYS = ("rgb", "depth", "label")
STRING_KEYS = ("name", "scene", "dataset")
ITEM_KEYS = TENSOR_KEYS + STRING_KEYS


@dataclass(frozen=True)
class SampleFiles:
    """Where one sample lives on disk."""

    name: str
    rgb: Path
    depth: Path
    label: Path


@dataclass(frozen=True)
class RawSample:
    """One sample as stored, validated: rgb [H,W,3] RGB order, depth [H,W] integer codes, label [H,W] uint8."""

    rgb: np.ndarray
    depth: np.ndarray
    label: np.ndarray


@dataclass(frozen=True)
class ItemRecipe:
    """How the stored arrays of one layout become items. Build it with `RGBDDataset.item_recipe` (checked
    arguments) or `luseg.data.build.item_recipe` (a data config)."""

    dataset: str  # the layout's name, written into every item
    size: Size | None = None  # (H, W), or None for the stored size
    depth_mode: str = DEFAULT_DEPTH_MODE
    max_range_m: float = DEFAULT_MAX_RANGE_M
    near_m: float = DEFAULT_NEAR_M
    depth_scale_m: float | None = None  # metres per depth code from the config; None = the layout's own
    layout_scales_m: Mapping[np.dtype, float] = field(default_factory=dict)  # the layout's, by stored dtype
    augment: Augment | None = None

    def scale_m(self, dtype: np.dtype) -> float | None:
        """Metres per depth code of a stored `dtype`, or None where the scale is unknown."""
        if self.depth_scale_m is not None:
            return self.depth_scale_m
        return self.layout_scales_m.get(np.dtype(dtype))


def item_from_arrays(
    raw: RawSample, recipe: ItemRecipe, *, name: str, scene: str = "", rng: np.random.Generator | None = None
) -> dict[str, Any]:
    """The item of one frame's stored arrays; `rng` draws the augmentation when `recipe.augment` is set."""
    rgb = resize_rgb(raw.rgb.astype(np.float32) / np.float32(np.iinfo(raw.rgb.dtype).max), recipe.size)
    depth = normalise(
        resize_nearest(raw.depth, recipe.size),
        recipe.depth_mode,
        scale_m=recipe.scale_m(raw.depth.dtype),
        max_range_m=recipe.max_range_m,
        near_m=recipe.near_m,
    )
    label = resize_nearest(raw.label, recipe.size)
    if recipe.augment is not None:
        if rng is None:
            raise ValueError("an augmenting recipe needs the sample's rng (luseg.data.augment_rng)")
        rgb, depth, label = recipe.augment(rgb, depth, label, rng)
    return make_item(rgb, depth, label, name=name, scene=scene, dataset=recipe.dataset)


def make_item(
    rgb: np.ndarray, depth: np.ndarray, label: np.ndarray, *, name: str, scene: str, dataset: str
) -> dict[str, Any]:
    """float32 rgb [H,W,3] in [0,1], float32 depth [H,W], integer label [H,W] -> the item dict."""
    return {
        "rgb": torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32)),
        "depth": torch.from_numpy(np.ascontiguousarray(depth[None], dtype=np.float32)),
        "label": torch.from_numpy(label.astype(np.int64)),
        "name": name,
        "scene": scene,
        "dataset": dataset,
    }


def check_item(item: dict[str, Any]) -> None:
    """Assert the contract (used by tests and by anyone adding a reader)."""
    assert set(item) >= set(ITEM_KEYS), f"missing keys {set(ITEM_KEYS) - set(item)}"
    rgb, depth, label = item["rgb"], item["depth"], item["label"]
    assert rgb.dtype == torch.float32 and rgb.ndim == 3 and rgb.shape[0] == 3
    assert depth.dtype == torch.float32 and depth.shape == (1, *rgb.shape[1:])
    assert label.dtype == torch.int64 and label.shape == rgb.shape[1:]
    assert float(rgb.min()) >= 0 and float(rgb.max()) <= 1
    assert bool(torch.isfinite(depth).all())
    assert all(isinstance(item[k], str) for k in STRING_KEYS)
