"""Writers for tiny real PNG datasets in both layouts, for the test_data_* modules (helpers, no tests)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

H, W = 12, 16


def write_png(path: Path, image: np.ndarray, rgb_order: bool = True) -> Path:
    """Write `image` as PNG; 3/4-channel images are given in RGB(A) order."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if image.ndim == 3 and rgb_order:
        image = image[:, :, [2, 1, 0, 3][: image.shape[2]]]
    assert cv2.imwrite(str(path), image)
    return path


def sample_arrays(
    index: int, size: tuple[int, int] = (H, W), depth_dtype=np.uint16
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Deterministic rgb [h,w,3] uint8, depth [h,w] (mm for uint16), label [h,w] in {0,1,2,255}."""
    h, w = size
    rng = np.random.default_rng(index)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    ys, xs = np.mgrid[0:h, 0:w]
    if depth_dtype == np.uint16:
        depth = (1000 + 250 * xs + 40 * ys + 7 * index).astype(np.uint16)  # millimetres
    else:
        depth = (10 + 10 * xs + ys + index).astype(np.uint8)
    label = ((xs // 4 + ys // 4) % 3).astype(np.uint8)
    label[0, 0] = 255
    return rgb, depth, label


def make_dataset(
    root: Path,
    layout: str = "lunarseg",
    splits: dict[str, list[str]] | None = None,
    size: tuple[int, int] = (H, W),
    depth_dtype=np.uint16,
) -> Path:
    """A valid dataset with split files and one PNG triple per name."""
    splits = (
        splits if splits is not None else {"train": ["a", "b", "c"], "validation": ["d"], "test": ["e", "f"]}
    )
    for split, names in splits.items():
        (root / f"{split}.txt").parent.mkdir(parents=True, exist_ok=True)
        (root / f"{split}.txt").write_text("".join(f"{n}\n" for n in names))
    index = 0
    for names in splits.values():
        for name in names:
            rgb, depth, label = sample_arrays(index, size, depth_dtype)
            for kind, image in zip(("rgb", "depth", "label"), (rgb, depth, label)):
                write_png(file_of(root, layout, kind, name), image)
            index += 1
    return root


def file_of(root: Path, layout: str, kind: str, name: str) -> Path:
    if layout == "lunarseg":
        folder = {"rgb": "image", "depth": "depth", "label": "label"}[kind]
        return root / folder / f"{name}.png"
    folder, prefix = {"rgb": ("left", "left"), "depth": ("depth", "depth"), "label": ("labels", "label")}[
        kind
    ]
    return root / folder / f"{prefix}{name}.png"
