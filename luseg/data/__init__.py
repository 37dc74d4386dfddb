"""The dataset API: LunarSeg and NPO readers, the item schema, augmentation, loaders.

    from luseg.data import build_dataset, make_loader, set_epoch
    train_set = build_dataset(cfg["data"], "train", train=True, seed=cfg["seed"])
    loader = make_loader(train_set, batch_size, train=True, seed=cfg["seed"], epoch=start_epoch)

Items: rgb float32 [3,H,W] in [0,1], depth float32 [1,H,W], label int64 [H,W], name, scene, dataset.
`dataset.scenes` lists each sample's scene tag without reading images. Bad files raise DatasetError.
A frame outside any split becomes an item the same way: `item_from_arrays(raw, item_recipe(cfg["data"]))`.

Modules, in reading order: sample (the item and how one is made), depth, transforms, size, files, base,
lunarseg, npo, build, loader, check, toy (a tiny dataset for smoke checks and tests), cli.
"""

from luseg.data.base import RGBDDataset
from luseg.data.build import DATASETS, build_dataset, item_recipe
from luseg.data.check import CheckReport, check_dataset
from luseg.data.depth import DEPTH_MODES, normalise, to_metres
from luseg.data.loader import EpochSampler, collate, make_loader, set_epoch
from luseg.data.lunarseg import SCENES, LunarSeg
from luseg.data.npo import NPO
from luseg.data.sample import ITEM_KEYS, ItemRecipe, RawSample, check_item, item_from_arrays
from luseg.data.transforms import Augment, augment_rng
from luseg.errors import DatasetError

__all__ = [
    "DATASETS",
    "DEPTH_MODES",
    "ITEM_KEYS",
    "NPO",
    "SCENES",
    "Augment",
    "CheckReport",
    "DatasetError",
    "EpochSampler",
    "ItemRecipe",
    "LunarSeg",
    "RGBDDataset",
    "RawSample",
    "augment_rng",
    "build_dataset",
    "check_dataset",
    "check_item",
    "collate",
    "item_from_arrays",
    "item_recipe",
    "make_loader",
    "normalise",
    "set_epoch",
    "to_metres",
]
