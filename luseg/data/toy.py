"""A toy dataset in the LunarSeg layout, written in seconds: for smoke checks (the DDP check in
`tools/ddp_check.py`) and for tests that need real PNG files.

Grey noisy ground with dark round craters (class 1) and bright rocks (class 2), 16-bit millimetre
depth that dips in craters and rises on rocks, a few ignore pixels, and scenes.csv tags that cycle
through HF/HR/LF/LR. Small enough to train on in seconds, structured enough that the loss falls.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from luseg.data.lunarseg import SCENES, SCENES_CSV


def write_toy_dataset(
    root: str | Path,
    n_train: int = 8,
    n_val: int = 4,
    n_test: int = 5,
    size: tuple[int, int] = (64, 64),
    seed: int = 0,
) -> Path:
    """Write a toy LunarSeg layout (image/, depth/, label/, split files, scenes.csv) under `root`."""
    root = Path(root)
    for sub in ("image", "depth", "label"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    rows, index = [], 0
    for split, n in {"train": n_train, "validation": n_val, "test": n_test}.items():
        names = [f"{i:05d}" for i in range(index, index + n)]
        for name in names:
            _write_frame(root, name, size, rng)
            rows.append(f"{name},{SCENES[index % len(SCENES)]}")
            index += 1
        (root / f"{split}.txt").write_text("".join(f"{n}\n" for n in names))
    (root / SCENES_CSV).write_text("name,scene\n" + "".join(f"{r}\n" for r in rows))
    return root


def _write_frame(root: Path, name: str, size: tuple[int, int], rng: np.random.Generator) -> None:
    h, w = size
    yy, xx = np.mgrid[0:h, 0:w]
    rgb = np.clip(rng.normal(120, 12, (h, w, 3)), 0, 255)
    depth = np.tile(np.linspace(20000, 3000, h)[:, None], (1, w))  # far at the top, near below
    label = np.zeros((h, w), np.uint8)
    for cls in (1, 2, 1, 2):
        r = rng.uniform(0.08, 0.18) * min(h, w)
        cy, cx = rng.uniform(r, h - r), rng.uniform(r, w - r)
        disc = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        label[disc] = cls
        rgb[disc] = (45, 45, 50) if cls == 1 else (215, 205, 190)
        depth[disc] += 400 if cls == 1 else -400
    label[0, :3] = 255  # a few ignore pixels, as real labels may have
    cv2.imwrite(str(root / "image" / f"{name}.png"), rgb.astype(np.uint8)[:, :, ::-1])
    cv2.imwrite(str(root / "depth" / f"{name}.png"), depth.astype(np.uint16))
    cv2.imwrite(str(root / "label" / f"{name}.png"), label)
