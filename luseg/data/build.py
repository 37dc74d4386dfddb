"""`build_dataset`: a reader from the `data:` section of a resolved config; `item_recipe`: the same
config's way of turning one frame into an item, for frames outside any split (`luseg predict`).

    data:
      dataset: lunarseg | npo
      root: data/lunarseg-sim
      size: [H, W] | null
      depth_mode: max | metric | inverse (default max)
      max_range_m: 65.535               (metric mode only)
      near_m: 1.0                       (inverse mode only: d = min(1, near_m / z))
      depth_scale_m: null               (metres per depth code; null = the layout's default)
      augment: null | {hflip: 0.5, scale: [0.75, 1.25], crop: true, brightness: 0.2, contrast: 0.2}
      limit: null | N                   (first N names of every split)
      cache: false                      (keep decoded frames in memory: later epochs skip PNG decoding)
      num_workers: 0                    (read by the loader, ignored here)

Augmentation applies only when `train` is true; evaluation data is never augmented.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from luseg.data.base import RGBDDataset
from luseg.data.depth import DEFAULT_DEPTH_MODE, DEFAULT_MAX_RANGE_M, DEFAULT_NEAR_M
from luseg.data.files import SIM_DONE, simulation_incomplete
from luseg.data.lunarseg import LunarSeg
from luseg.data.npo import NPO
from luseg.data.sample import ItemRecipe
from luseg.errors import LusegError

DATASETS: dict[str, type[RGBDDataset]] = {"lunarseg": LunarSeg, "npo": NPO}
_DATASET_KEYS = {
    "dataset",
    "root",
    "size",
    "depth_mode",
    "max_range_m",
    "depth_scale_m",
    "augment",
    "limit",
    "near_m",
    "cache",
}
# Keys of the same section that belong to the loader, not the reader.
LOADER_KEYS = {"num_workers", "pin_memory"}


def build_dataset(data_cfg: Mapping[str, Any], split: str, train: bool, *, seed: int = 0) -> RGBDDataset:
    """The reader for `split` configured by `data_cfg` (augmented only if `train`)."""
    unknown = sorted(set(data_cfg) - _DATASET_KEYS - LOADER_KEYS)
    if unknown:
        known = ", ".join(sorted(_DATASET_KEYS | LOADER_KEYS))
        raise LusegError(f"data: unknown key(s) {', '.join(unknown)} (known: {known})")
    layout = layout_of(data_cfg)
    if not data_cfg.get("root"):
        raise LusegError("data.root: missing (the dataset folder)")
    if simulation_incomplete(data_cfg["root"]):
        raise LusegError(
            f"data.root {data_cfg['root']}: an unfinished simulation (no {SIM_DONE} yet): nothing trains or "
            "evaluates on it; rerun the `luseg simulate` that made it (it finishes the folder)"
        )
    return layout(
        data_cfg["root"],
        split,
        **_reader_settings(data_cfg),
        augment=data_cfg.get("augment") if train else None,
        limit=data_cfg.get("limit"),
        seed=seed,
        cache=bool(data_cfg.get("cache")),
    )


def item_recipe(data_cfg: Mapping[str, Any]) -> ItemRecipe:
    """How the dataset of `data_cfg` prepares a frame for the network, without augmentation."""
    return layout_of(data_cfg).item_recipe(**_reader_settings(data_cfg))


def layout_of(data_cfg: Mapping[str, Any]) -> type[RGBDDataset]:
    kind = data_cfg.get("dataset", "lunarseg")
    if kind not in DATASETS:
        raise LusegError(f"data.dataset: {kind!r} is not one of {', '.join(DATASETS)}")
    return DATASETS[kind]


def _reader_settings(data_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The settings that decide an item's values, with the defaults of a null or missing key."""
    return {
        "size": data_cfg.get("size"),
        "depth_mode": data_cfg.get("depth_mode") or DEFAULT_DEPTH_MODE,
        "max_range_m": data_cfg.get("max_range_m") or DEFAULT_MAX_RANGE_M,
        "depth_scale_m": data_cfg.get("depth_scale_m"),
        "near_m": data_cfg.get("near_m") or DEFAULT_NEAR_M,
    }
