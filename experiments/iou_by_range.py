"""Crater and rock IoU by distance from the camera: where on the test split a network finds obstacles.

    python experiments/iou_by_range.py RUN [RUN ...] [--bands 0,5,10,20] [--split test] [--data-root ROOT]

Each run folder's best checkpoint predicts every frame of the split; the pixels are binned by their
ground-truth planar depth (16-bit millimetres, the simulator's and LunarSeg's encoding; pixels without
depth, the sky, are left out) and one confusion matrix is summed per band. Printed per run and band:
crater (negative) and rock (positive) IoU, and the labelled pixels of each class. Runs given together
with one label (`label=RUN,RUN,...`) are summed over their seeds.

It answers what one test mIoU cannot: whether a method loses the near field (large, shallow craters
that fill the view) or the far field (obstacles a few pixels wide), e.g. why the RGB-only Stage I
network trails depth. Needs a dataset layout with metric depth (LunarSeg, LunarSeg-sim).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from luseg.data.build import build_dataset
from luseg.data.files import read_depth
from luseg.errors import LusegError
from luseg.evaluation.evaluate import load_run_model
from luseg.runs import Run

NEGATIVE, POSITIVE = 1, 2


def band_counts(run_dir: Path, bands: list[float], split: str, data_root: str | None) -> np.ndarray:
    """[band, true class, predicted class] pixel counts of one run on `split`."""
    model, cfg, _ = load_run_model(Run(run_dir))
    model.eval()
    data_cfg = {**cfg["data"], "cache": False, **({"root": data_root} if data_root else {})}
    dataset = build_dataset(data_cfg, split, train=False)
    scale = dataset.depth_codes_m.get(np.dtype(np.uint16))
    edges = np.asarray([*bands, np.inf])
    counts = np.zeros((len(bands), 3, 3), np.int64)
    with torch.inference_mode():
        for i in range(len(dataset)):
            item = dataset[i]
            batch = {k: v[None] if torch.is_tensor(v) else v for k, v in item.items()}
            pred = model(batch)["logits"].argmax(1)[0].numpy()
            label = item["label"].numpy()
            raw = read_depth(dataset.files[i].depth)
            if raw.dtype != np.uint16 or scale is None:
                raise LusegError(f"{dataset.files[i].depth}: no metric depth (16-bit millimetres expected)")
            if raw.shape != label.shape:
                raise LusegError(f"{run_dir}: data.size resizes the frames; run this at the stored size")
            metres = raw.astype(np.float64) * scale
            band = np.searchsorted(edges, metres, side="right") - 1
            keep = (raw > 0) & (label != 255) & (band >= 0) & (band < len(bands))
            np.add.at(counts, (band[keep], label[keep], pred[keep]), 1)
    return counts


def iou(c: np.ndarray, k: int) -> float:
    union = c[k, :].sum() + c[:, k].sum() - c[k, k]
    return 100.0 * c[k, k] / union if union else float("nan")


def band_name(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g} m" if np.isfinite(hi) else f">= {lo:g} m"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders, or label=RUN,RUN,... to sum seeds")
    p.add_argument("--bands", default="0,5,10,20", help="lower band edges in metres (default: 0,5,10,20)")
    p.add_argument("--split", default="test")
    p.add_argument(
        "--data-root", default=None, help="dataset folder (default: each run's data.root, from here)"
    )
    args = p.parse_args(argv)
    bands = sorted(float(b) for b in args.bands.split(","))
    edges = [*bands, float("inf")]
    rows = []
    for spec in args.runs:
        label, _, paths = spec.rpartition("=")
        folders = [Path(x) for x in paths.split(",")]
        try:
            counts = sum(band_counts(f, bands, args.split, args.data_root) for f in folders)
        except LusegError as err:  # a relative data.root read from elsewhere, no checkpoint, no metric depth
            print(f"error: {err}", file=sys.stderr)
            return 2
        for b, c in enumerate(counts):
            rows.append(
                f"| {label or folders[0].name} | {band_name(edges[b], edges[b + 1])} | {iou(c, NEGATIVE):.1f} | "
                f"{iou(c, POSITIVE):.1f} | {c[NEGATIVE].sum()} | {c[POSITIVE].sum()} |"
            )
    print("| Run | Band | IoU crater | IoU rock | crater px | rock px |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
