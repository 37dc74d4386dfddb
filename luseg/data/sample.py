"""The dataset item schema shared by every reader, model and evaluator (DESIGN §3.1).

An item is a dict:
  rgb     float32 [3,H,W] in [0,1]  (RGB order, /255 only — no ImageNet mean/std, luseg.md §11.3)
  depth   float32 [1,H,W]           (normalised as configured, see `luseg.data.depth`)
  label   int64   [H,W]             (0 background, 1 negative, 2 positive, 255 ignore)
  name    str, scene str (HF/HR/LF/LR or ""), dataset str ("lunarseg" / "npo")
A batch has the same keys, tensors stacked, the strings as lists (`luseg.data.loader.collate`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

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
